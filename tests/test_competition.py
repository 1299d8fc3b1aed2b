"""Open competitions end to end, through the command line as a team would use it: every way in
(a class by file and by module path, an installed plugin, a Python and a Node process bot, an
SB3 model) enters a scenario run and a ladder tournament from YAML alone; real misbehaving bots
are faults in the results and the reports; a run with a bot resumes; process bots play on the
Ray backend as on the local one. All slow (each is one or more subprocess runs of seconds).
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
KITS = ROOT / "examples" / "agents"
BOTS = Path(__file__).resolve().parent / "bots"
HORIZON = 4

pytestmark = pytest.mark.slow


def marketsim(*args: object, cwd: Path, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "marketsim", *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
    )


def rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def needs_node() -> None:
    if shutil.which("node") is None:
        pytest.skip("node is not on PATH (CI installs it): the Node starter bot cannot run")


def bot_folder(tmp: Path, name: str, script: str) -> Path:
    """A folder holding one test bot (``tests/bots``) and the loop it shares."""
    folder = tmp / name
    folder.mkdir()
    for file in (script, "botlib.py"):
        shutil.copy(BOTS / file, folder / file)
    return folder


def test_every_kind_of_agent_enters_a_scenario_run(tmp_path: Path) -> None:
    needs_node()
    result = marketsim(
        "run",
        ROOT / "scenarios" / "open_competition.yaml",
        "--episodes",
        "1",
        "--set",
        f"market.horizon={HORIZON}",
        "--out",
        tmp_path / "run",
        "--no-progress",
        cwd=tmp_path,
    )
    assert result.returncode == 0, result.stderr
    run = tmp_path / "run"
    played = {r["platform"]: r["agent"] for r in rows(run / "metrics.csv")}
    assert played["platform_1"] == f"{KITS / 'python_class' / 'policy.py'}:CellRule"
    assert played["platform_2"] == "order_mix"
    assert played["platform_3"] == played["platform_4"] == "process"
    assert {r["faults"] for r in rows(run / "metrics.csv")} == {"0"}
    assert not (run / "faults.csv").exists()
    assert (run / "report.md").is_file()


def test_a_class_by_module_path_enters_a_run(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(KITS / "python_class"), str(ROOT)])}
    result = marketsim(
        "run",
        ROOT / "scenarios" / "user_agent.yaml",
        "--episodes",
        "1",
        "--set",
        f"market.horizon={HORIZON}",
        "--set",
        "platforms.platform_1.agent=policy:CellRule",
        "--out",
        tmp_path / "run",
        "--no-progress",
        cwd=tmp_path,
        env=env,
    )
    assert result.returncode == 0, result.stderr
    agents_played = {r["platform"]: r["agent"] for r in rows(tmp_path / "run" / "metrics.csv")}
    assert agents_played["platform_1"] == "policy:CellRule"


def test_every_starter_kit_enters_a_ladder_as_it_is(tmp_path: Path) -> None:
    """The kits copied as a host would receive them; the SB3 kit's model trained by its own
    train.py; every kit entered (none refused), ranked, with no fault."""
    needs_node()
    kits = tmp_path / "submissions"
    shutil.copytree(KITS, kits, ignore=shutil.ignore_patterns("model.zip", "__pycache__"))
    trained = subprocess.run(
        [sys.executable, kits / "sb3" / "train.py", "--steps", "120", "--horizon", str(HORIZON)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert trained.returncode == 0, trained.stderr
    cup = tmp_path / "ladder.yaml"
    cup.write_text(
        yaml.safe_dump(
            {
                "name": "kits",
                "market": {"profile": "beijing", "horizon": HORIZON},
                "entrants": {"always": {"agent": "always_accept"}},
                "entrants_from": "submissions",
                "seats": ["platform_1"],
                "backgrounds": {"low": {"agent": "fixed_ratio", "params": {"ratio": 0.3}}},
                "seeds": [0],
                "eval_episodes": 1,
                "reference": "always",
            }
        )
    )
    result = marketsim("tournament", cup, "--out", tmp_path / "out", "--no-progress", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "not entered" not in result.stderr
    expected = {p.parent.name for p in KITS.glob("*/agent.yaml")} | {"always"}
    results = rows(tmp_path / "out" / "results.csv")
    assert {r["entrant"] for r in results} == expected
    assert {r["focal_faults"] for r in results} == {"0"}
    report = (tmp_path / "out" / "report.md").read_text()
    for name in expected:
        assert f"`{name}`" in report


def test_misbehaving_bots_are_faults_in_a_tournament_and_its_report(tmp_path: Path) -> None:
    """Real bots: one prints garbage once a day (its second fault disqualifies it), one exits
    mid-day (a crash); a well-behaved bot in the background; the tournament completes."""
    subs = tmp_path / "subs"
    subs.mkdir()
    for name, script in (("garbage", "garbage.py"), ("exiter", "exiter.py")):
        folder = bot_folder(subs, name, script)
        spec = {"agent": "process", "params": {"command": ["python", script], "max_faults": 2}}
        (folder / "agent.yaml").write_text(yaml.safe_dump(spec))
    mirror = bot_folder(tmp_path, "mirror", "mirror.py")
    cup = tmp_path / "cup.yaml"
    background = {"agent": "process", "params": {"command": ["python", "mirror.py"]}}
    background["params"]["cwd"] = str(mirror)
    cup.write_text(
        yaml.safe_dump(
            {
                "name": "faulty",
                "market": {"profile": "beijing", "horizon": HORIZON},
                "entrants": {"always": {"agent": "always_accept"}},
                "entrants_from": "subs",
                "seats": ["platform_1"],
                "backgrounds": {"bots": background},
                "seeds": [0],
                "eval_episodes": 2,
                "reference": "always",
            }
        )
    )
    result = marketsim("tournament", cup, "--out", tmp_path / "out", "--no-progress", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    out = tmp_path / "out"
    results = {(r["entrant"], r["episode"]): r for r in rows(out / "results.csv")}
    assert results[("always", "0")]["focal_faults"] == "0"
    assert results[("garbage", "0")]["focal_faults"] == "1"  # garbage at act 1 of each day
    assert results[("garbage", "0")]["focal_disqualified"] == "False"
    assert results[("garbage", "1")]["focal_disqualified"] == "True"
    assert results[("exiter", "1")]["focal_disqualified"] == "True"
    faults = rows(out / "faults.csv")
    kinds = {(f["entrant"], f["kind"]) for f in faults}
    assert {("garbage", "malformed"), ("garbage", "disqualified"), ("exiter", "crash")} <= kinds
    # the well-behaved background bot made none; the fallback played the faulted intervals
    assert {f["platform"] for f in faults} == {"platform_1"}
    report = (out / "report.md").read_text()
    assert "## Faults" in report and "`garbage`" in report and "`exiter`" in report
    # always-accept's days are those of a tournament without the faulty entrants
    assert float(results[("always", "0")]["focal_revenue"]) > 0


def test_a_run_with_a_bot_resumes_and_tells_it_the_next_episode(tmp_path: Path) -> None:
    folder = bot_folder(tmp_path, "mirror", "mirror.py")
    scenario = yaml.safe_load((ROOT / "scenarios" / "five_platforms.yaml").read_text())
    scenario["market"]["horizon"] = HORIZON
    scenario["focal"] = "platform_1"
    scenario["platforms"] = {
        "platform_1": {
            "agent": "process",
            "params": {"command": ["python", "mirror.py", "seen.jsonl"], "cwd": str(folder)},
        },
        "default": {"agent": "fixed_ratio", "params": {"ratio": 0.3}},
    }
    scenario["training"] = {"episodes": 1, "checkpoint_every": 1}
    path = tmp_path / "bot.yaml"
    path.write_text(yaml.safe_dump(scenario))
    run = tmp_path / "run"
    first = marketsim("run", path, "--out", run, "--no-progress", cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    again = marketsim("run", path, "--out", run, "--resume", "--episodes", "2", cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    seen = [json.loads(line) for line in (folder / "seen.jsonl").read_text().splitlines()]
    assert [m["episode"] for m in seen if m["type"] == "init"] == [0, 1]
    assert [m["episode"] for m in seen if m["type"] == "begin"] == [0, 1]
    mine = [r for r in rows(run / "metrics.csv") if r["platform"] == "platform_1"]
    assert [int(r["episode"]) for r in mine] == [0, 1]


def test_process_bots_play_on_ray_as_on_the_local_backend(tmp_path: Path) -> None:
    pytest.importorskip("ray")
    entrants = {}
    for kit in ("python_bot", "node_bot") if shutil.which("node") else ("python_bot",):
        spec = yaml.safe_load((KITS / kit / "agent.yaml").read_text())
        spec["params"]["cwd"] = str(KITS / kit)
        entrants[kit] = spec
    cup = tmp_path / "cup.yaml"
    cup.write_text(
        yaml.safe_dump(
            {
                "name": "bots",
                "market": {"profile": "beijing", "horizon": HORIZON},
                "entrants": entrants,
                "seats": ["platform_1", "platform_5"],
                "backgrounds": {"low": {"agent": "fixed_ratio", "params": {"ratio": 0.3}}},
                "seeds": [0],
                "eval_episodes": 1,
            }
        )
    )
    outs = {}
    for backend in ("local", "ray"):
        out = tmp_path / backend
        result = marketsim(
            "tournament", cup, "--out", out, "--backend", backend, "--workers", "2",
            "--no-progress", cwd=tmp_path,
        )  # fmt: skip
        assert result.returncode == 0, result.stderr
        outs[backend] = out
        assert (out / "logs").is_dir()  # each match's bots wrote their stderr there
    local, ray = (rows(outs[b] / "results.csv") for b in ("local", "ray"))
    assert local == ray and {r["focal_faults"] for r in ray} == {"0"}
