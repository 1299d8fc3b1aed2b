"""``marketsim run`` through a subprocess, on a tiny budget (CleanRL's smoke-test style)."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from marketsim.lab.rundir import METRIC_COLUMNS

ROOT = Path(__file__).parents[1]
HORIZON = 8  # two hours of 15-minute intervals: enough to exercise every output


def tiny_scenario(folder: Path, name: str = "tiny", **extra: object) -> Path:
    data = yaml.safe_load((ROOT / "scenarios" / "five_platforms.yaml").read_text())
    data["name"] = name
    data["market"]["horizon"] = HORIZON
    # The CLI's own behaviour, on a rule-based lineup (training has tests/test_resume.py).
    data["platforms"]["platform_1"] = {"agent": "always_accept"}
    data.update(extra)
    path = folder / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def marketsim(*args: str | Path, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "marketsim", *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=120,
    )


def assert_one_line_error(result: subprocess.CompletedProcess[str], *words: str) -> None:
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("marketsim: error: ")
    for word in words:
        assert word in lines[0]


def test_run_writes_a_complete_run_folder_and_never_overwrites_it(tmp_path: Path) -> None:
    scenario = tiny_scenario(tmp_path, name="tiny")
    result = marketsim("run", scenario, "--episodes", "1", "--seed", "3", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stderr
    (out,) = (tmp_path / "runs" / "tiny").iterdir()  # runs/<name>/<YYYYmmdd-HHMMSS>
    assert len(out.name) == len("20250101-120000")
    assert f"report: {out.relative_to(tmp_path) / 'report.md'}" in result.stdout

    for name in ("config.yaml", "metrics.csv", "traces.npz", "report.md"):
        assert (out / name).is_file(), name
    assert list(out.glob("*.png")), "no figures"

    config = yaml.safe_load((out / "config.yaml").read_text())
    assert config["seed"] == 3 and config["training"]["episodes"] == 1  # flags are recorded
    assert config["market"]["horizon"] == HORIZON

    with open(out / "metrics.csv", newline="") as fh:
        reader = csv.DictReader(fh)
        rows = list(reader)
    assert list(reader.fieldnames or [])[: len(METRIC_COLUMNS)] == list(METRIC_COLUMNS)
    assert [r["platform"] for r in rows] == [f"platform_{k}" for k in range(1, 6)]
    assert {r["episode"] for r in rows} == {"0"}
    focal = rows[0]
    assert focal["agent"] == "always_accept" and focal["learn"] == "False"
    assert float(focal["reward"]) == pytest.approx(float(focal["revenue"]))
    assert float(focal["revenue"]) == pytest.approx(
        float(focal["revenue_standard"]) + float(focal["revenue_discount"])
    )
    matched = sum(int(focal[f"matched_{j}"]) for j in (1, 2, 3))
    assert float(focal["match_rate"]) == pytest.approx(matched / int(focal["idle_drivers"]))
    assert sum(float(r["share"]) for r in rows) == pytest.approx(1.0)

    # A second run into the same folder is refused, and the first run's files are untouched.
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}  # checkpoints/ too
    again = marketsim(
        "run", scenario, "--episodes", "1", "--no-progress", "--out", out, cwd=tmp_path
    )
    assert_one_line_error(again, "already holds a run")
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def test_typo_is_one_line_exit_2(tmp_path: Path) -> None:
    scenario = tiny_scenario(tmp_path)
    text = scenario.read_text().replace("episodes:", "episdes:", 1)
    scenario.write_text(text)
    result = marketsim("run", scenario, "--out", tmp_path / "run", cwd=tmp_path)
    assert_one_line_error(result, "training.episdes", "did you mean 'episodes'?")
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["run", "missing.yaml"], ["scenario file not found", "missing.yaml"]),
        (["run", "{scenario}", "--episodes", "-1"], ["--episodes", "-1"]),
        (["run", "{scenario}", "--episodes", "many"], ["--episodes"]),
        (["run", "{scenario}", "--seed", "-3"], ["--seed"]),
        (["run", "{scenario}", "--frobnicate"], ["--frobnicate"]),
        (["run"], ["SCENARIO"]),
        ([], ["COMMAND"]),
    ],
)
def test_bad_input_is_one_line_exit_2(args: list[str], words: list[str], tmp_path: Path) -> None:
    scenario = tiny_scenario(tmp_path)
    result = marketsim(*[a.format(scenario=scenario) for a in args], cwd=tmp_path)
    assert_one_line_error(result, *words)


@pytest.mark.skipif(os.name != "posix", reason="needs POSIX signals")
def test_ctrl_c_keeps_finished_episodes_and_exits_130(tmp_path: Path) -> None:
    scenario = tiny_scenario(tmp_path)
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "marketsim", "run", scenario, "--episodes", "100000", "--out", out],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # A child of a non-interactive shell may inherit SIGINT ignored; restore the default.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    metrics = out / "metrics.csv"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if metrics.exists() and len(metrics.read_text().splitlines()) > 1 + 5:
            break
        time.sleep(0.1)
    else:
        proc.kill()
        pytest.fail("no episode finished within 60 s")
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr
    assert "interrupted after" in stderr
    with open(metrics, newline="") as fh:
        rows = list(csv.DictReader(fh))
    episodes = {int(r["episode"]) for r in rows}
    assert len(rows) == 5 * len(episodes)  # whole episodes only
    assert episodes == set(range(len(episodes)))
    report = (out / "report.md").read_text()
    assert f"{len(episodes)} episode(s) recorded" in report


# Slow lane (CI's `make test-slow`): 18 s; Scenario.with_, which --set
# goes through, is tested in process in test_scenario.py
@pytest.mark.slow
def test_set_changes_a_key_for_one_run_validated_as_the_file(tmp_path: Path) -> None:
    scenario = tiny_scenario(tmp_path)
    out = tmp_path / "set"
    result = marketsim(
        "run", scenario, "--out", out, "--no-progress",
        "--set", "training.episodes=1",
        "--set", "platforms.default.params.ratio=0.55",
        "--set", "market.fares.per_distance=2.5e-1",
        cwd=tmp_path,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    config = yaml.safe_load((out / "config.yaml").read_text())
    assert config["training"]["episodes"] == 1
    assert config["platforms"]["platform_2"]["params"]["ratio"] == 0.55
    assert config["market"]["fares"]["per_distance"] == 0.25  # 2.5e-1: a YAML 1.2 float
    with open(out / "metrics.csv", newline="", encoding="utf-8") as fh:
        assert {r["episode"] for r in csv.DictReader(fh)} == {"0"}
    # The file is untouched: the setting lives in the run's config.yaml only.
    assert yaml.safe_load(scenario.read_text())["training"] != config["training"]

    bad = [
        ("platforms.default.params.ratoi=0.5", "platforms.default.params.ratoi", "ratio"),
        ("platforms.default.params.ratio=2", "platforms.default.params.ratio", "[0, 1]"),
        ("platforms.platform_2.params.ratio=0.5", "platforms.platform_2.agent: missing"),
        ("training.episodes", "--set wants KEY=VALUE", "training.episodes"),
        ("name.x=1", "name: is not a section", "name.x cannot be set"),
        ("training.episodes=[1", "training.episodes: --set value is not YAML", "[1"),
    ]
    for setting, *words in bad:
        result = marketsim("run", scenario, "--set", setting, cwd=tmp_path)
        assert_one_line_error(result, *words)
    result = marketsim(
        "run", "--out", out, "--resume", "--set", "training.episodes=2", cwd=tmp_path
    )
    assert_one_line_error(result, "--set", "config.yaml")
