"""The "Faults" section of a run's ``report.md``: what its out-of-process agents did wrong.

Read from the run's ``faults.csv`` (``marketsim.lab.faults``); a run without faults has no such
file and its report no such section. The section counts the faults per platform and kind (with
the phases they came in), names the disqualified platforms, and quotes the first few messages,
so a team sees at once whether its bot or the fallback played its days.
"""

from __future__ import annotations

import pandas as pd

from marketsim.lab.faults import DISQUALIFIED, FAULTS_FILE, LOGS_DIR

FIRST_MESSAGES = 5  # messages quoted in the report; faults.csv has them all


def faults_section(faults: pd.DataFrame) -> list[str]:
    """The section's lines (``## Faults`` first), or none for an empty ``faults``
    (``faults.read_faults``)."""
    if faults.empty:
        return []
    lines = [
        "",
        "## Faults",
        "",
        f"{len(faults)} fault(s) of out-of-process agents (`{FAULTS_FILE}`; each agent's",
        f"stderr is in `{LOGS_DIR}/`). A faulted interval was played by the agent's fallback",
        "policy, and every figure of this report counts it as the fallback played it.",
        "",
        "| platform | kind | faults | phases |",
        "|---|---|---:|---|",
    ]
    for (platform, kind), mine in faults.groupby(["platform", "kind"], sort=False):
        phases = ", ".join(f"{p} {n}" for p, n in mine["phase"].value_counts(sort=False).items())
        lines.append(f"| `{platform}` | {kind} | {len(mine)} | {phases} |")
    out = faults[faults["kind"] == DISQUALIFIED]
    if not out.empty:
        lines += ["", "Disqualified (the fallback played the rest):", ""]
        lines += [f"- `{r.platform}`: {_where(r)}: {r.message}" for r in out.itertuples()]
    lines += ["", f"The first {min(FIRST_MESSAGES, len(faults))}:", ""]
    lines += [
        f"- `{r.platform}`, {_where(r)}, interval {r.interval}: {r.message}"
        for r in faults.head(FIRST_MESSAGES).itertuples()
    ]
    return lines


def _where(row: object) -> str:
    """``train day 3``, or ``eval day 0 (seat platform_1, policy scenario)``."""
    text = f"{row.phase} day {row.day}"  # type: ignore[attr-defined]
    seat = getattr(row, "seat", None)
    if isinstance(seat, str) and seat:
        text += f" (seat {seat}, policy {row.policy})"  # type: ignore[attr-defined]
    return text
