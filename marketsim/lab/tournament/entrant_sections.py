"""The tournament report's sections about the entrants rather than their results: where each
came from (the tournament file, or a ladder folder with its hash; the submissions not entered
and the entrants removed) and the faults each made (``report.write_report`` places them).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from marketsim.lab.reports.document import Document
from marketsim.lab.tournament.ladder import short
from marketsim.lab.tournament.standings import entrant_faults


def ladder_section(doc: Document, config: dict[str, Any], ranked: list[str]) -> None:
    """Where each entrant came from: a ladder folder (and its hash) or the file."""
    doc.h("Entrants")
    ladder = config.get("ladder") or {}
    rows = []
    for name in [*ranked, *(n for n in config["entrants"] if n not in ranked)]:
        entry = ladder.get(name)
        source = "the tournament file" if entry is None else f"`{Path(entry['folder']).name}/`"
        digest = "" if entry is None else f"`{short(entry['hash'])}`"
        rows.append([f"`{name}`", f"`{config['entrants'][name]['agent']}`", source, digest])
    doc.table(["entrant", "agent", "from", "folder hash"], rows, "llll")
    doc.p(
        f"Ladder: every subfolder of `{config['entrants_from']}` holding an `agent.yaml`. The",
        "folder hash (SHA-256 of its files' paths and contents, `__pycache__` and dot-folders",
        "skipped; its first 12 hex digits here, all of it in `results.csv`'s `entrant_hash`)",
        "is taken when the tournament is loaded; a rerun after a folder changed stops unless",
        "given `--replay-changed`.",
    )
    not_entered = config.get("not_entered") or {}
    if not_entered:
        doc.p("Not entered (the submission does not load; fix it and rerun to add it):")
        doc.table(["folder", "why"], [[f"`{n}/`", why] for n, why in not_entered.items()], "ll")
    removed = config.get("removed") or {}
    if removed:
        doc.p(
            "Removed since their matches were recorded (their records stay in `matches/`, out",
            "of `results.csv` and the ranking): "
            + ", ".join(
                f"`{n}` (`{Path(e.get('folder', n)).name}/`, hash `{short(e.get('hash', ''))}`)"
                for n, e in removed.items()
            )
            + ".",
        )


def faults_section(doc: Document, results: Any, faults: Any, entrants: list[str]) -> None:
    """Each entrant's faults as the focal platform and its disqualified matches; the other
    platforms' faults by background. Nothing when no agent faulted."""
    table = entrant_faults(results, faults, entrants)
    others = faults[faults["platform"] != faults["seat"]] if not faults.empty else faults
    if not table and others.empty:
        return
    doc.h("Faults")
    if table:
        doc.table(
            ["entrant", "faults", "by kind", "disqualified matches"],
            [
                [
                    f"`{f.entrant}`",
                    str(f.faults),
                    ", ".join(f"{k} {n}" for k, n in f.by_kind.items()),
                    f"{f.disqualified} of {f.matches}",
                ]
                for f in table
            ],
            "lrlr",
        )
    if not others.empty:
        counts = others["background"].value_counts(sort=False)
        doc.p(
            "Faults of the other platforms, by background: "
            + ", ".join(f"`{b}` {n}" for b, n in counts.items())
            + "."
        )
    doc.p(
        "A fault (a timeout, a crash, a malformed or out-of-bounds reply of an out-of-process",
        "agent) is one interval played by the agent's fallback: for an entrant the seat's",
        "background policy. After too many the agent is disqualified and the fallback plays",
        "the rest of the match; the ranking counts those days as played. Every fault, with",
        "its message, is in `faults.csv`; each agent's stderr in `logs/<match>/`.",
    )
