"""Are a refactor's outputs byte-identical? Five runs on two revisions, every file compared.

    .venv/bin/python tools/ab_outputs.py --base REV [--new REV] [--keep DIR]

``--base`` and ``--new`` are git revisions of this repository; each is exported with
``git archive`` into a temporary folder (``--new`` defaults to the working tree as it is, with
uncommitted changes) and run with this interpreter, its tree first on ``PYTHONPATH``. Each
revision plays, into its own folder:

- ``tiny``: a small pi-DDPG run (8 intervals a day, 3 episodes, 2 evaluation days);
- ``five``: 2 days of ``scenarios/five_platforms.yaml``;
- ``seeds``: the tiny scenario with ``--seeds 0-1`` (learners batched as a population);
- ``cup``: ``tournaments/baseline_cup.yaml`` (135 matches);
- ``exp``: a two-variant experiment on the tiny scenario with a ``refiner_gain`` section.

Then every file of the base's folders must exist in the new ones with the same bytes,
checkpoints included. Ignored, because they are clocks: lock files and logs, the timestamp
line of ``config.yaml`` and ``tournament.yaml``, a checkpoint's ``written`` time (and the
hashes of the manifest that covers it), a match record's ``seconds``, the cup report's
``Compute: N worker-minutes``; and the output folder's own path. About 2 minutes per revision
on 2 cores. Exit code 1 if any file differs or is missing.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

TINY = """name: tiny
seed: 3
market: {profile: beijing, horizon: 8}
focal: platform_1
platforms:
  platform_1:
    agent: pi_ddpg
    learn: true
    params: {batch_size: 16, learning_starts: 16, buffer_size: 2000, hidden_channels: 4,
             noise_decay_episodes: 3}
  default: {agent: fixed_ratio, params: {ratio: 0.3}}
training: {episodes: 3}
evaluation: {episodes: 2}
"""
EXPERIMENT = """name: tinyexp
scenario: tiny.yaml
variants:
  pi: {}
  ddpg: {platforms.platform_1.agent: ddpg}
budgets:
  quick: {seeds: [0, 1], episodes: 3, evaluation: 2}
refiner_gain: {variant: pi, checkpoints: [2, 3], steps: [2, 4], days: 1}
"""
CLOCKS = (
    (rb"^# Resolved (scenario|tournament).*\n", b""),
    (rb"Compute: [0-9.]+ worker-minutes", b"Compute: X"),
    (rb'"(written|sha256|seconds)": ("[^"]*"|[0-9.e+-]+)', b""),
)


def export(rev: str | None, into: Path) -> Path:
    """The tree of ``rev`` (None: the working tree) in ``into``."""
    into.mkdir(parents=True)
    if rev is None:
        files = subprocess.run(
            ["git", "ls-files", "-co", "--exclude-standard", "-z"],
            cwd=ROOT,
            check=True,
            capture_output=True,
        ).stdout.split(b"\0")
        for name in filter(None, files):
            source = ROOT / name.decode()
            if source.is_file():
                target = into / name.decode()
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_bytes(source.read_bytes())
    else:
        archive = subprocess.run(
            ["git", "archive", rev], cwd=ROOT, check=True, capture_output=True
        ).stdout
        subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return into


def play(tree: Path, out: Path) -> None:
    """The five runs of ``tree`` into ``out``."""
    out.mkdir(parents=True)
    (out / "tiny.yaml").write_text(TINY, encoding="utf-8")
    (out / "exp.yaml").write_text(EXPERIMENT, encoding="utf-8")
    env = {**os.environ, "PYTHONPATH": str(tree)}
    quiet = ["--no-progress"]
    runs = {
        "tiny": ["run", str(out / "tiny.yaml"), "--out", str(out / "tiny")],
        "five": [
            "run",
            "scenarios/five_platforms.yaml",
            "--episodes",
            "2",
            "--out",
            str(out / "five"),
        ],
        "seeds": ["run", str(out / "tiny.yaml"), "--seeds", "0-1", "--out", str(out / "seeds")],
        "cup": ["tournament", "tournaments/baseline_cup.yaml", "--out", str(out / "cup")],
        "exp": ["experiment", str(out / "exp.yaml"), "--out", str(out / "exp"), "--workers", "2"],
    }
    for name, args in runs.items():
        with open(out / f"{name}.log", "w", encoding="utf-8") as log:
            code = subprocess.run(
                [sys.executable, "-m", "marketsim", *args, *quiet],
                cwd=tree,
                env=env,
                stdout=log,
                stderr=subprocess.STDOUT,
            ).returncode
        print(f"  {name}: exit {code}", flush=True)


def same(a: bytes, b: bytes, root_a: Path, root_b: Path) -> bool:
    """Equal bytes, or equal once the clocks and the folders' own paths are taken out."""
    if a == b:
        return True

    def norm(data: bytes, root: Path) -> bytes:
        data = data.replace(str(root).encode(), b"OUT")
        for pattern, replacement in CLOCKS:
            data = re.sub(pattern, replacement, data, flags=re.M)
        return data

    return norm(a, root_a) == norm(b, root_b)


def compare(base: Path, new: Path) -> list[str]:
    """Every file of ``base`` that is missing or differs in ``new``."""
    problems = []
    for path in sorted(p for p in base.rglob("*") if p.is_file()):
        if path.suffix == ".log" or path.name == ".marketsim.lock":
            continue
        rel = path.relative_to(base)
        other = new / rel
        if not other.is_file():
            problems.append(f"missing: {rel}")
        elif not same(path.read_bytes(), other.read_bytes(), base, new):
            problems.append(f"differs: {rel}")
    return problems


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", required=True, help="git revision to compare against")
    parser.add_argument("--new", help="git revision (default: the working tree)")
    parser.add_argument("--keep", type=Path, help="keep the trees and outputs in this new folder")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="ab-outputs-") as scratch:
        work = args.keep or Path(scratch)
        folders = {}
        for label, rev in (("base", args.base), ("new", args.new)):
            print(f"{label}: {rev or 'working tree'}", flush=True)
            tree = export(rev, work / label / "tree")
            folders[label] = work / label / "out"
            play(tree, folders[label])
        problems = compare(folders["base"], folders["new"])
        files = sum(1 for p in folders["base"].rglob("*") if p.is_file())
        print(json.dumps({"files": files, "differ_or_missing": len(problems)}))
        for line in problems[:50]:
            print(f"  {line}")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
