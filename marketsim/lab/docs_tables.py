"""The key tables of ``docs/scenarios.md``, ``docs/tournaments.md`` and
``docs/reproduction.md`` (experiment files), and the table of ``marketsim calibrate``'s options
in ``docs/calibration.md``, generated from the models that validate them, so what the docs say
is what is checked.

A table sits between ``<!-- BEGIN generated: NAME -->`` and ``<!-- END generated: NAME -->``;
everything else in the docs is written by hand. ``python -m marketsim.lab.docs_tables`` rewrites
the tables in place; ``--check`` only says whether they are current
(``tests/test_schema.py::test_the_docs_tables_are_generated_from_the_models`` fails while one
is stale).
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Callable
from pathlib import Path

import agents
from marketsim.calibration.options import CalibrationOptions
from marketsim.lab import scenario
from marketsim.lab.experiment import config as experiment
from marketsim.lab.tournament import config as tournament
from marketsim.schema import Config, field_default, field_meaning, field_type, markdown_table

DOCS = Path(__file__).resolve().parents[2] / "docs"
BLOCK = re.compile(
    r"(<!-- BEGIN generated: (?P<name>[\w.-]+) -->\n)(?P<body>.*?)"
    r"(<!-- END generated: (?P=name) -->)",
    re.DOTALL,
)


def params_table(kinds: tuple[str, ...] | None = None) -> str:
    """Every built-in agent kind's parameters (not those of packages installed here): kind,
    parameter, type, default, range and meaning. A kind that extends another lists only the
    parameters it adds."""
    rows = ["| kind | parameter | type | default | range / meaning |", "|---|---|---|---|---|"]
    for kind in kinds or built_in_kinds():
        model = agents.param_model(kind)
        inherited = _inherited(model)
        own = [n for n in model.model_fields if n not in inherited]
        if not model.model_fields:
            rows.append(f"| `{kind}` | (none) | | | |")
        for name in own:
            info = model.model_fields[name]
            rows.append(
                f"| `{kind}` | `{name}` | {field_type(info)} | {field_default(info)} | "
                f"{field_meaning(info)} |"
            )
        if inherited:
            base = _kind_of(_parent(model))
            rows.append(f"| `{kind}` | every parameter of `{base}` | | | as for `{base}` |")
    return "\n".join(rows)


def flags_table(model: type[Config]) -> str:
    """A command's options: flag, the model's field (the Python API's keyword), type, default,
    range and meaning; each field's ``json_schema_extra`` gives its ``flag``."""
    rows = ["| flag | option | type | default | range / meaning |", "|---|---|---|---|---|"]
    for name, info in model.model_fields.items():
        extra = info.json_schema_extra if isinstance(info.json_schema_extra, dict) else {}
        kind = field_type(info).removesuffix(" or null")  # a flag not given is the default
        flag = str(extra["flag"]).replace("|", "\\|")  # a `|` in a cell ends it in Markdown
        rows.append(
            f"| `{flag}` | `{name}` | {kind} | {field_default(info)} | {field_meaning(info)} |"
        )
    return "\n".join(rows)


def _parent(model: type[Config]) -> type[Config]:
    return next(b for b in model.__mro__[1:] if issubclass(b, Config) and b.model_fields)


def _inherited(model: type[Config]) -> set[str]:
    parents = [b for b in model.__mro__[1:] if issubclass(b, Config) and b.model_fields]
    return set(parents[0].model_fields) if parents else set()


def built_in_kinds() -> tuple[str, ...]:
    """The kinds the project's own modules register (``agents/``): not an installed
    package's, nor one a test or a user's script registered in this process."""
    return tuple(
        k
        for k in agents.kinds(plugins=False)
        if agents.agent_class(k).__module__.split(".")[0] == "agents"
    )


def _kind_of(model: type[Config]) -> str:
    return next(k for k in built_in_kinds() if agents.param_model(k) is model)


TABLES: dict[str, Callable[[], str]] = {
    "scenario": lambda: markdown_table(scenario.Scenario),
    "scenario.market": lambda: markdown_table(scenario.MarketConfig),
    "scenario.market.fares": lambda: markdown_table(scenario.FaresConfig),
    "scenario.platform": lambda: markdown_table(scenario.PlatformConfig),
    "agent.params": params_table,
    "scenario.training": lambda: markdown_table(scenario.TrainingConfig),
    "scenario.evaluation": lambda: markdown_table(scenario.EvaluationConfig),
    "scenario.output": lambda: markdown_table(scenario.OutputConfig),
    "tournament": lambda: markdown_table(tournament.TournamentFile),
    "tournament.entrant": lambda: markdown_table(
        tournament.EntrantConfig, names=["train_episodes"]
    ),
    "experiment": lambda: markdown_table(experiment.ExperimentFile),
    "experiment.budget": lambda: markdown_table(experiment.BudgetConfig),
    "experiment.refiner_gain": lambda: markdown_table(experiment.RefinerGainConfig),
    "calibration.options": lambda: flags_table(CalibrationOptions),
}
FILES = ("scenarios.md", "tournaments.md", "reproduction.md", "calibration.md")


def render(text: str) -> str:
    """``text`` with every generated block replaced by its current table."""

    def replace(match: re.Match[str]) -> str:
        name = match["name"]
        if name not in TABLES:
            raise KeyError(f"unknown generated table {name!r}; known: {', '.join(TABLES)}")
        return f"{match[1]}{TABLES[name]()}\n{match[4]}"

    return BLOCK.sub(replace, text)


def stale(docs: Path = DOCS) -> list[Path]:
    """The docs whose generated tables are out of date."""
    return [docs / f for f in FILES if render((docs / f).read_text()) != (docs / f).read_text()]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m marketsim.lab.docs_tables", description=__doc__
    )
    parser.add_argument("--check", action="store_true", help="only report stale tables")
    args = parser.parse_args(argv)
    old = stale()
    if args.check:
        for path in old:
            print(f"{path}: generated tables are stale; run python -m marketsim.lab.docs_tables")
        return 1 if old else 0
    for path in old:
        path.write_text(render(path.read_text()))
        print(f"rewrote the tables of {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
