"""Agents from outside the project (``agents.user``): classes by module and file path, the
adapter of plain classes, installed packages' kinds (entry points), the one-line errors, and
their acceptance in scenarios, tournaments, experiments and the command line."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

import agents
from marketsim import MarketEnv, load_scenario
from marketsim.lab.cli import main
from marketsim.lab.docs_tables import built_in_kinds
from marketsim.lab.experiment.config import load_experiment
from marketsim.lab.scenario import Scenario, ScenarioError
from marketsim.lab.tournament import Match, Tournament, play_match, run_tournament

ROOT = Path(__file__).parents[1]
KIT = ROOT / "examples" / "agents" / "python_class"
PLUGIN = ROOT / "examples" / "agents" / "plugin"

POLICIES = """
import numpy as np
from pydantic import Field

import agents
from marketsim.schema import Number


class HalfParams(agents.AgentParams):
    ratio: Number(0, 1) = Field(0.5, description="the ratio everywhere")


class Half(agents.Agent):
    '''A constant ratio, as an Agent subclass.'''

    Params = HalfParams

    def act(self, obs, explore=False):
        return self._constant(self.config.ratio)


class Counting:
    '''A plain class that learns: it counts its rewards.'''

    def __init__(self, action_space, seed, ratio=1.0):
        self.shape, self.seed, self.ratio = action_space.shape, seed, ratio
        self.rewards = 0.0
        self.days = 0

    def begin_episode(self):
        self.days += 1

    def act(self, obs):
        return [self.ratio] * self.shape[0]

    def observe(self, obs, action, reward, next_obs, terminated, truncated):
        self.rewards += reward


class Wrong:
    def act(self, obs):
        return np.zeros(3)


class Needs:
    def __init__(self, level):
        self.level = level

    def act(self, obs):
        return 0.0


class Picky:
    def __init__(self, **options):
        if options:
            raise TypeError(f"Picky takes no {sorted(options)}")

    def act(self, obs):
        return 0.0


class Silent:
    pass


class Abstract(agents.Agent):
    pass


not_a_class = 3
"""


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    """A folder with ``policies.py`` (the classes above) and ``broken.py`` (fails to import)."""
    (tmp_path / "policies.py").write_text(POLICIES)
    (tmp_path / "broken.py").write_text("raise RuntimeError('no GPU\\nhere')\n")
    return tmp_path


@pytest.fixture(scope="module")
def env() -> MarketEnv:
    return MarketEnv(horizon=4)


def make(kind: str, env: MarketEnv, **params: object) -> agents.Agent:
    return agents.make(kind, env=env, platform="platform_1", seed=7, **params)


def first_obs(env: MarketEnv) -> np.ndarray:
    return env.reset(seed=0)[0]["platform_1"]


# --------------------------------------------------------------------------- classes


def test_an_agent_subclass_by_file_path_round_trips_through_save_and_load(
    folder: Path, env: MarketEnv, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(folder)
    agent = make("policies.py:Half", env, ratio=0.25)  # relative: to the working directory
    kind = f"{folder.resolve() / 'policies.py'}:Half"
    assert agent.kind == kind and agent.params == {"ratio": 0.25}
    assert agents.agent_class(kind) is type(agent)  # the file is imported once
    assert np.all(agent.act(first_obs(env)) == np.float32(0.25))
    agent.save(tmp_path / "saved")
    monkeypatch.chdir(tmp_path)  # the saved kind is absolute: it loads from anywhere
    loaded = agents.load(tmp_path / "saved")
    assert type(loaded) is type(agent) and loaded.params == {"ratio": 0.25}
    with pytest.raises(agents.ParamsError, match="ratio: must lie in"):
        make(kind, env, ratio=2.0)  # its Params model validates


def test_a_plain_class_by_module_path_is_adapted(
    folder: Path, env: MarketEnv, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.syspath_prepend(str(folder))
    agent = make("policies:Counting", env, ratio=0.5)
    assert agent.kind == "policies:Counting" and agent.learns
    policy = agent.policy  # the user's object, given the spaces and the seed it names
    assert policy.seed == 7 and policy.ratio == 0.5
    agent.begin_episode()
    obs = first_obs(env)
    action = agent.act(obs)
    assert action.dtype == np.float32 and action.shape == env.action_space("platform_1").shape
    assert agent.observe(obs, action, 2.5, obs, False, False) == {}
    assert (policy.days, policy.rewards) == (1, 2.5)
    assert agent.end_episode() == {}
    assert agents.agent_class("policies:Counting") is type(agent)


@pytest.mark.parametrize(
    ("kind", "params", "expected"),
    [
        ("policies:Counting", {"ratoi": 1}, "policies:Counting: ratoi: unknown parameter of "),
        ("policies:Needs", {}, "policies:Needs: level: missing: Needs() requires it"),
        ("policies:Picky", {"x": 1}, "policies:Picky: Picky(): TypeError: Picky takes no ['x']"),
    ],
)
def test_a_plain_class_constructor_rejects_params_as_a_params_error(
    folder: Path,
    env: MarketEnv,
    monkeypatch: pytest.MonkeyPatch,
    kind: str,
    params: dict,
    expected: str,
) -> None:
    monkeypatch.syspath_prepend(str(folder))
    with pytest.raises(agents.ParamsError) as caught:
        make(kind, env, **params)
    assert expected in str(caught.value) and "\n" not in str(caught.value)


def test_a_plain_action_of_the_wrong_shape_is_a_clear_error(
    folder: Path, env: MarketEnv, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.syspath_prepend(str(folder))
    agent = make("policies:Wrong", env)
    n = env.action_space("platform_1").shape[0]
    with pytest.raises(ValueError, match=rf"act returned an action of shape \(3,\); .* \({n},\)"):
        agent.act(first_obs(env))


@pytest.mark.parametrize(
    ("kind", "expected"),
    [
        ("policies.py:", "agent 'policies.py:': expected package.module:ClassName or"),
        ("not a module:X", "expected package.module:ClassName or path/to/file.py:ClassName"),
        ("missing.py:X", "agent file not found: {folder}/missing.py"),
        ("broken.py:X", "cannot import '{folder}/broken.py': RuntimeError: no GPU here"),
        ("nosuch.mod:X", "cannot import 'nosuch.mod': No module named 'nosuch'"),
        ("policies.py:Halv", "'{folder}/policies.py' has no class 'Halv'; did you mean 'Half'?"),
        ("policies.py:Silent", "class 'Silent' of '{folder}/policies.py' has no act method"),
        ("policies.py:Abstract", "class 'Abstract' of '{folder}/policies.py' does not define act"),
        ("policies.py:not_a_class", "'not_a_class' of '{folder}/policies.py' is not a class"),
        ("nosuch_kind", "unknown agent kind 'nosuch_kind'; known kinds: always_accept"),
    ],
)
def test_a_class_that_cannot_be_had_is_one_line_naming_the_cause(
    folder: Path, monkeypatch: pytest.MonkeyPatch, kind: str, expected: str
) -> None:
    monkeypatch.chdir(folder)
    with pytest.raises(ValueError) as caught:
        agents.agent_class(kind)
    message = str(caught.value)
    assert expected.format(folder=folder.resolve()) in message
    assert "\n" not in message and "Traceback" not in message


# --------------------------------------------------------------------------- scenarios


def scenario_data(agent: str, **entry: object) -> dict:
    return {
        "market": {"horizon": 4},
        "platforms": {
            "platform_2": {"agent": agent, **entry},
            "default": {"agent": "fixed_ratio"},
        },
        "training": {"episodes": 1, "checkpoint_every": 0},
        "evaluation": {"episodes": 1},
    }


def test_a_scenario_resolves_a_class_file_against_its_folder_and_stores_it_absolute(
    folder: Path, tmp_path: Path
) -> None:
    sub = tmp_path / "scenarios"
    sub.mkdir()
    path = sub / "mine.yaml"
    data = scenario_data("../policies.py:Half", params={"ratio": 0.75})
    path.write_text(yaml.safe_dump(data))
    scenario = load_scenario(path)
    kind = f"{folder.resolve() / 'policies.py'}:Half"
    assert scenario.platforms["platform_2"].agent == kind
    assert scenario.platforms["platform_2"].params == {"ratio": 0.75}
    again = Scenario.from_dict(scenario.to_dict(), base_dir="/")  # config.yaml, anywhere
    assert again.platforms["platform_2"] == scenario.platforms["platform_2"]


@pytest.mark.parametrize(
    ("entry", "expected"),
    [
        (
            {"agent": "nosuch.mod:X"},
            "platforms.platform_2.agent: cannot import 'nosuch.mod': No module named 'nosuch'",
        ),
        ({"agent": "policies.py:Silent"}, "platforms.platform_2.agent: class 'Silent' of "),
        (
            {"agent": "policies.py:Half", "params": {"ratio": 3}},
            "platforms.platform_2.params.ratio: must lie in [0, 1]",
        ),
        (
            {"agent": "policies.py:Needs"},
            "platforms.platform_2.params.level: missing: Needs() requires it",
        ),
        (
            {"agent": "policies.py:Half", "learn": True},
            "platforms.platform_2.learn: '{folder}/policies.py:Half' does not learn",
        ),
        (
            {"agent": "policies.py:Counting", "params": {"seed": 3}},
            "platforms.platform_2.params.seed: is given by the host, not a parameter",
        ),
        (
            {"agent": "grredy"},
            "platforms.platform_2.agent: unknown agent kind 'grredy'",
        ),
    ],
)
def test_a_scenario_reports_a_user_class_problem_under_its_field(
    folder: Path, entry: dict, expected: str
) -> None:
    data = scenario_data(**entry)
    with pytest.raises(ScenarioError) as caught:
        Scenario.from_dict(data, base_dir=folder)
    assert expected.format(folder=folder.resolve()) in str(caught.value)
    assert "\n" not in str(caught.value)


def test_a_plain_class_that_observes_may_learn(folder: Path) -> None:
    scenario = Scenario.from_dict(
        scenario_data("policies.py:Counting", learn=True), base_dir=folder
    )
    assert scenario.learners == ("platform_2",)


def test_the_shipped_user_agent_scenario_seats_the_starter_kit() -> None:
    scenario = load_scenario(ROOT / "scenarios" / "user_agent.yaml")
    entry = scenario.platforms["platform_1"]
    assert entry.agent == f"{(KIT / 'policy.py').resolve()}:CellRule"
    kit = yaml.safe_load((KIT / "agent.yaml").read_text())
    assert kit["agent"] == "policy.py:CellRule"
    env = MarketEnv(horizon=4)
    rule = agents.make(entry.agent, env=env, platform="platform_1", **entry.params)
    action = rule.act(first_obs(env))
    assert action.shape == env.action_space("platform_1").shape
    assert np.all((action >= 0) & (action <= 1))


def test_an_experiment_variant_may_seat_a_user_class(folder: Path) -> None:
    base = scenario_data("fixed_ratio")
    (folder / "base.yaml").write_text(yaml.safe_dump(base))
    variants = {
        "rule": {},
        "mine": {"platforms.platform_2": {"agent": "policies.py:Half", "params": {"ratio": 0.2}}},
    }
    experiment = {
        "scenario": "base.yaml",
        "variants": variants,
        "budgets": {"quick": {"seeds": [0], "episodes": 1}},
    }
    (folder / "exp.yaml").write_text(yaml.safe_dump(experiment))
    loaded = load_experiment(folder / "exp.yaml")
    entry = loaded.scenarios["mine"].platforms["platform_2"]
    assert entry.agent == f"{folder.resolve() / 'policies.py'}:Half"
    assert entry.params == {"ratio": 0.2}


@pytest.mark.slow
def test_marketsim_experiment_trains_a_variant_that_seats_a_user_class(folder: Path) -> None:
    (folder / "base.yaml").write_text(yaml.safe_dump(scenario_data("fixed_ratio")))
    mine = {"platforms.platform_1": {"agent": "policies.py:Counting", "learn": True}}
    experiment = {
        "scenario": "base.yaml",
        "variants": {"rule": {}, "mine": mine},
        "budgets": {"quick": {"seeds": [0], "episodes": 1}},
    }
    (folder / "exp.yaml").write_text(yaml.safe_dump(experiment))
    ran = python("-m", "marketsim", "experiment", "exp.yaml", "--out", "out", "--no-progress",
                 pythonpath=[], cwd=folder)  # fmt: skip
    assert ran.returncode == 0, ran.stderr
    variant = yaml.safe_load((folder / "out" / "scenarios" / "mine.yaml").read_text())
    assert variant["platforms"]["platform_1"]["agent"] == f"{folder.resolve()}/policies.py:Counting"
    assert "mine" in (folder / "out" / "results.csv").read_text()


# --------------------------------------------------------------------------- tournaments


def tournament_data() -> dict:
    return {
        "name": "user_cup",
        "market": {"horizon": 4},
        "entrants": {
            "always": {"agent": "always_accept"},
            "half": {"agent": "policies.py:Half", "params": {"ratio": 0.5}},
            "counting": {"agent": "policies.py:Counting", "train_episodes": 1},
        },
        "seats": ["platform_1"],
        "backgrounds": {
            "low": {"agent": "fixed_ratio"},
            "halves": {"agent": "policies.py:Half", "params": {"ratio": 0.4}},
        },
        "seeds": [0],
        "eval_episodes": 1,
    }


def test_a_tournament_takes_user_classes_as_entrants_and_backgrounds(folder: Path) -> None:
    """A plain class with ``observe`` learns when given training days."""
    tournament = Tournament.from_dict(tournament_data(), base_dir=folder)
    assert tournament.entrants["counting"].learns and not tournament.entrants["half"].learns
    assert tournament.backgrounds["halves"].agent == f"{folder.resolve()}/policies.py:Half"
    record = play_match(tournament, Match("counting", "platform_1", "halves", 0))
    assert record.match.entrant == "counting"
    again = Tournament.from_dict(tournament.to_dict())  # its resolved file, from anywhere
    assert again.entrants["half"].spec == tournament.entrants["half"].spec


@pytest.mark.slow
def test_a_tournaments_workers_import_a_class_file_again(folder: Path, tmp_path: Path) -> None:
    """The local backend's workers fork from a forkserver: each imports the class again from
    its absolute path."""
    tournament = Tournament.from_dict(tournament_data(), base_dir=folder)
    outcome = run_tournament(tournament, tmp_path / "out", workers=2, progress=False, report=False)
    assert outcome.played == 6 and not outcome.failed


# --------------------------------------------------------------------------- plugins


def python(*args: str, pythonpath: list[Path], cwd: Path) -> subprocess.CompletedProcess[str]:
    """A fresh interpreter whose path holds ``pythonpath`` and this tree (so its entry-point
    metadata is its own, not this process's cached view)."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(map(str, [*pythonpath, ROOT]))}
    return subprocess.run(
        [sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=120
    )


def fake_installed(site: Path, name: str, version: str, entry_points: dict[str, str]) -> None:
    """What ``pip install`` leaves for a distribution's metadata: a ``.dist-info`` folder."""
    info = site / f"{name.replace('-', '_')}-{version}.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n")
    lines = [f"{k} = {v}" for k, v in entry_points.items()]
    (info / "entry_points.txt").write_text("[marketsim.agents]\n" + "\n".join(lines) + "\n")


CHECK_PLUGINS = """
import contextlib, io, json, agents, marketsim
from marketsim.lab.cli import main
env = marketsim.MarketEnv(horizon=4)
agent = agents.make("order_mix", env=env, platform="platform_1", surplus_ratio=0.5)
obs = env.reset(seed=0)[0]["platform_1"]
try:
    agents.agent_class("broken_kind")
except ValueError as err:
    broken = str(err)
listed = io.StringIO()
with contextlib.redirect_stdout(listed):
    try:
        main(["agents", "order_mix", "broken_kind", "--json"])
    except SystemExit as stop:  # broken_kind does not load
        assert stop.code == 2
print(json.dumps({"kinds": agents.kinds(), "kind": agent.kind, "type": type(agent).__name__,
                  "shape": list(agent.act(obs).shape), "broken": broken,
                  "listed": json.loads(listed.getvalue())}))
"""


def test_an_entry_point_kind_is_listed_loaded_and_a_broken_one_breaks_no_other(
    tmp_path: Path,
) -> None:
    site = tmp_path / "site"
    fake_installed(site, "marketsim-order-mix", "0.1.0", {"order_mix": "order_mix:OrderMix"})
    fake_installed(site, "broken-plugin", "2.0", {"broken_kind": "nosuch_plugin:Agent"})
    result = python("-c", CHECK_PLUGINS, pythonpath=[site, PLUGIN], cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    seen = json.loads(result.stdout)
    assert {"order_mix", "broken_kind", "always_accept"} <= set(seen["kinds"])
    assert seen["kind"] == "order_mix" and seen["type"] == "OrderMix"
    assert seen["shape"] == [37]
    cause = (
        "cannot load agent kind 'broken_kind' (broken-plugin 2.0, nosuch_plugin:Agent): "
        "No module named 'nosuch_plugin'"
    )
    assert seen["broken"] == cause
    info, broken = seen["listed"]
    assert info["source"] == "entry point of marketsim-order-mix 0.1.0 (order_mix:OrderMix)"
    assert info["params"] == {"surplus_ratio": 1.0} and info["error"] is None
    assert info["doc"].startswith("The option on, in each cell, for the share")
    assert broken["source"] == "entry point of broken-plugin 2.0 (nosuch_plugin:Agent)"
    assert broken["error"] == cause
    assert result.stderr.strip().splitlines() == [f"marketsim: error: broken_kind: {cause}"]


@pytest.mark.slow
def test_the_plugin_kit_installs_with_pip_and_marketsim_agents_lists_it(tmp_path: Path) -> None:
    target = tmp_path / "site"
    source = shutil.copytree(PLUGIN, tmp_path / "plugin")  # pip builds in the source folder
    install = subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation"]
        + ["--target", str(target), str(source)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert install.returncode == 0, install.stderr
    listed = python("-m", "marketsim", "agents", pythonpath=[target], cwd=tmp_path)
    assert listed.returncode == 0, listed.stderr
    text = listed.stdout
    assert "order_mix  [entry point of marketsim-order-mix 0.1.0 (order_mix:OrderMix)]" in text
    assert "params: surplus_ratio=1.0" in text
    for kind in built_in_kinds():  # not a kind another test registered in this process
        assert f"{kind}  [built-in (agents." in text
    kit = tmp_path / "kit.yaml"
    kit.write_text(
        yaml.safe_dump({**scenario_data("order_mix", params={"surplus_ratio": 1.0}), "name": "kit"})
    )
    ran = python(
        "-m", "marketsim", "run", kit, "--out", tmp_path / "run", "--no-progress",
        pythonpath=[target], cwd=tmp_path,
    )  # fmt: skip
    assert ran.returncode == 0, ran.stderr


# --------------------------------------------------------------------------- the CLI


def test_marketsim_run_reports_a_bad_class_in_one_line(
    folder: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = folder / "bad.yaml"
    bad.write_text(yaml.safe_dump(scenario_data("nosuch.mod:X")))
    with pytest.raises(SystemExit) as stop:
        main(["run", str(bad), "--out", str(folder / "run"), "--no-progress"])
    assert stop.value.code == 2 and not (folder / "run").exists()
    assert capsys.readouterr().err.splitlines() == [
        f"marketsim: error: {bad}: platforms.platform_2.agent: cannot import 'nosuch.mod': "
        "No module named 'nosuch'"
    ]


def test_marketsim_agents_describes_a_class_and_fails_on_one_that_does_not_load(
    folder: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(folder)
    assert main(["agents", "policies.py:Half", "policies.py:Counting"]) == 0
    path = folder.resolve() / "policies.py"
    assert capsys.readouterr().out.splitlines() == [
        f"{path}:Half  [file {path}]",
        "    A constant ratio, as an Agent subclass.",
        "    params: ratio=0.5",
        f"{path}:Counting  [file {path}]",
        "    A plain class that learns: it counts its rewards.",
        "    params: ratio=1.0",
    ]
    with pytest.raises(SystemExit) as stop:
        main(["agents", "policies.py:Silent"])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert err.splitlines() == [
        f"marketsim: error: {path}:Silent: class 'Silent' of '{path}' has no act method: "
        "subclass agents.Agent, or define act(obs)"
    ]


def test_marketsim_agents_lists_the_built_in_kinds(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["agents", "--json"]) == 0
    listed = {info["kind"]: info for info in json.loads(capsys.readouterr().out)}
    assert set(agents.kinds()) <= set(listed)
    assert listed["fixed_ratio"]["source"] == "built-in (agents.rules)"
    assert listed["fixed_ratio"]["params"] == {"ratio": 0.3}
    assert listed["threshold"]["doc"].startswith("Keep off the option only as many drivers")


@pytest.mark.slow
def test_marketsim_run_plays_a_class_file_and_records_it_absolute(folder: Path) -> None:
    good = folder / "good.yaml"
    good.write_text(yaml.safe_dump(scenario_data("policies.py:Counting", params={"ratio": 0.5})))
    ran = python("-m", "marketsim", "run", good, "--out", "run", "--no-progress",
                 pythonpath=[], cwd=folder)  # fmt: skip
    assert ran.returncode == 0, ran.stderr
    config = yaml.safe_load((folder / "run" / "config.yaml").read_text())
    assert config["platforms"]["platform_2"]["agent"] == f"{folder.resolve()}/policies.py:Counting"


@pytest.mark.slow
def test_marketsim_tournament_takes_user_classes_and_module_paths(
    folder: Path, tmp_path: Path
) -> None:
    data = tournament_data()
    data["entrants"]["mix"] = {"agent": "order_mix:OrderMix"}  # from the PYTHONPATH
    data["backgrounds"] = {"halves": data["backgrounds"]["halves"]}
    (folder / "cup.yaml").write_text(yaml.safe_dump(data))
    played = python(
        "-m", "marketsim", "tournament", "cup.yaml", "--out", "out", "--workers", "2",
        "--no-progress", pythonpath=[PLUGIN], cwd=folder,
    )  # fmt: skip
    assert played.returncode == 0, played.stderr
    results = (folder / "out" / "results.csv").read_text()
    for entrant in ("always", "half", "counting", "mix"):
        assert f"{entrant},platform_1,halves" in results
    resolved = yaml.safe_load((folder / "out" / "tournament.yaml").read_text())
    assert resolved["entrants"]["half"]["agent"] == f"{folder.resolve()}/policies.py:Half"
