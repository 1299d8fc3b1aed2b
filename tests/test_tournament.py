"""Tournaments: identical results on every backend and worker count, resume after an
interruption, common random numbers across entrants, the report, the file's validation, and
the multi-learner section of run reports."""

from __future__ import annotations

import argparse
import copy
import csv
import importlib.util
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
import yaml

from marketsim.lab.tournament import (
    Match,
    Tournament,
    TournamentError,
    load_tournament,
    play_match,
    run_tournament,
)
from marketsim.lab.tournament.cli import add_cli, run_cli
from marketsim.lab.tournament.matches import MATCHES_DIR, RESULT_COLUMNS, RESULTS_FILE

ROOT = Path(__file__).parents[1]
HAS_RAY = importlib.util.find_spec("ray") is not None
TINY_LEARNER = {
    "batch_size": 8,
    "learning_starts": 8,
    "hidden_channels": 4,
    "buffer_size": 500,
    "refine_steps_max": 2,
}


def tiny(**changes: Any) -> dict[str, Any]:
    """A tournament of 8 matches that runs in seconds: 2 entrants (one learning), 2 seats,
    1 background, 2 seeds, 2 evaluation days of 6 intervals."""
    data: dict[str, Any] = {
        "name": "tiny_cup",
        "market": {"profile": "beijing", "horizon": 6},
        "entrants": {
            "always": {"agent": "always_accept"},
            "pi": {"agent": "pi_ddpg", "train_episodes": 2, "params": dict(TINY_LEARNER)},
        },
        "seats": ["platform_1", "platform_5"],
        "backgrounds": {"low": {"agent": "fixed_ratio", "params": {"ratio": 0.3}}},
        "seeds": [0, 1],
        "eval_episodes": 2,
    }
    data.update(changes)
    return data


def results_text(out: Path) -> str:
    return (out / RESULTS_FILE).read_text(encoding="utf-8")


def read_rows(out: Path) -> list[dict[str, str]]:
    with open(out / RESULTS_FILE, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny tournament on the local backend with 2 workers, report included."""
    out = tmp_path_factory.mktemp("tournament") / "two_workers"
    outcome = run_tournament(Tournament.from_dict(tiny()), out, workers=2, progress=False)
    assert outcome.played == 8 and not outcome.failed
    return out


# --------------------------------------------------------------------------- results


def test_results_have_one_sorted_row_per_evaluation_day(reference_run: Path) -> None:
    rows = read_rows(reference_run)
    with open(reference_run / RESULTS_FILE, newline="", encoding="utf-8") as fh:
        assert next(csv.reader(fh)) == list(RESULT_COLUMNS)
    assert len(rows) == 2 * 2 * 1 * 2 * 2  # entrants x seats x backgrounds x seeds x days
    keys = [(r["entrant"], r["seat"], r["seed"], int(r["episode"])) for r in rows]
    expected = [
        (e, s, str(seed), d)
        for e in ("always", "pi")
        for s in ("platform_1", "platform_5")
        for seed in (0, 1)
        for d in (0, 1)
    ]
    assert keys == expected  # the file's order, whatever order the matches finished in
    for r in rows:
        served = sum(int(r[f"market_served_{j}"]) for j in (1, 2, 3))
        orders = sum(int(r[f"market_orders_{j}"]) for j in (1, 2, 3))
        assert float(r["market_service_rate"]) == pytest.approx(served / orders, rel=1e-9)
        assert float(r["focal_revenue"]) <= float(r["market_revenue"]) + 1e-9
        assert 0.0 <= float(r["market_gini"]) <= 1.0
    trained = {r["train_episodes"] for r in rows if r["entrant"] == "pi"}
    assert trained == {"2"}


def test_evaluation_days_are_common_to_all_entrants(reference_run: Path) -> None:
    rows = read_rows(reference_run)
    by_day: dict[tuple[str, str, str, str], dict[str, tuple[str, ...]]] = {}
    for r in rows:
        key = (r["seat"], r["background"], r["seed"], r["episode"])
        market = (r["env_seed"], r["market_orders_1"], r["market_orders_2"], r["market_orders_3"])
        by_day.setdefault(key, {})[r["entrant"]] = market
    for key, markets in by_day.items():
        assert set(markets) == {"always", "pi"}, key
        # The same seed and the same order arrivals for both entrants (common random numbers).
        assert len(set(markets.values())) == 1, key
    # Days differ between seeds and between days of one seed.
    seeds = {(k[2], k[3]): next(iter(v.values()))[0] for k, v in by_day.items()}
    assert len(set(seeds.values())) == 4


# Slow lane (CI's `make test-slow`): 20 s, most of it starting Ray; the fast lane plays a match in
# this process against a worker's record
@pytest.mark.slow
def test_one_or_two_workers_and_ray_give_identical_results(
    reference_run: Path, tmp_path: Path
) -> None:
    tournament = Tournament.from_dict(tiny())
    one = tmp_path / "one_worker"
    run_tournament(tournament, one, workers=1, progress=False, report=False)
    assert results_text(one) == results_text(reference_run)
    if not HAS_RAY:
        pytest.skip("ray is not installed (pip install 'marketsim[ray]')")
    ray_out = tmp_path / "ray"
    run_tournament(tournament, ray_out, backend="ray", workers=2, progress=False, report=False)
    assert results_text(ray_out) == results_text(reference_run)


def test_a_match_in_this_process_equals_the_workers_record(reference_run: Path) -> None:
    tournament = Tournament.from_dict(tiny())
    record = play_match(tournament, Match("pi", "platform_5", "low", 1))
    rows = [
        r
        for r in read_rows(reference_run)
        if r["entrant"] == "pi" and r["seat"] == "platform_5" and r["seed"] == "1"
    ]
    assert [float(r["focal_revenue"]) for r in rows] == pytest.approx(
        [r["focal_revenue"] for r in record.rows], rel=1e-11
    )
    assert len(record.training) == 2
    assert {"revenue", "always_accept_revenue", "mean_action"} <= set(record.training[0])


# --------------------------------------------------------------------------- resume


class Stop(Exception):
    pass


def test_an_interrupted_tournament_resumes_to_the_same_results(
    reference_run: Path, tmp_path: Path
) -> None:
    tournament = Tournament.from_dict(tiny())
    out = tmp_path / "interrupted"
    seen: list[str] = []

    def stop_after_three(record: Any) -> None:
        seen.append(record.match.key)
        if len(seen) == 3:
            raise Stop

    with pytest.raises(Stop):
        run_tournament(tournament, out, workers=1, progress=False, on_record=stop_after_three)
    recorded = sorted(p.stem for p in (out / MATCHES_DIR).glob("*.json"))
    assert recorded == sorted(seen)  # each match recorded the moment it finished
    assert len(read_rows(out)) == 3 * 2  # results.csv already holds the finished matches

    again = run_tournament(tournament, out, workers=2, progress=False, report=False)
    assert again.recorded_before == 3 and again.played == 5
    assert results_text(out) == results_text(reference_run)

    third = run_tournament(tournament, out, workers=2, progress=False, report=False)
    assert third.played == 0  # nothing left: every match is skipped


def test_a_folder_with_another_tournament_is_refused(reference_run: Path) -> None:
    before = results_text(reference_run)
    changed = Tournament.from_dict(tiny(eval_episodes=3))
    with pytest.raises(TournamentError, match=r"eval_episodes is 3 in the file given, 2 in"):
        run_tournament(changed, reference_run, progress=False)
    other_params = tiny()
    other_params["entrants"]["pi"]["params"]["batch_size"] = 16
    with pytest.raises(TournamentError, match=r"entrants\.pi\.params\.batch_size"):
        run_tournament(Tournament.from_dict(other_params), reference_run, progress=False)
    assert results_text(reference_run) == before  # nothing touched


def test_a_second_process_on_a_folder_in_use_is_refused_at_once(tmp_path: Path) -> None:
    path = tmp_path / "cup.yaml"
    path.write_text(yaml.safe_dump(tiny()))
    out = tmp_path / "out"
    # Another process holds the folder, as a tournament playing into it does.
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLD_LOCK, str(out)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        second = subprocess.run(
            [sys.executable, "-m", "marketsim", "tournament", str(path), "--out", str(out)],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert second.returncode == 2, second.stderr
        (line,) = second.stderr.strip().splitlines()
        assert line.startswith(f"marketsim: error: {out} is in use by another marketsim process")
        assert f"(pid {holder.pid})" in line
        with pytest.raises(TournamentError, match="in use by another marketsim process"):
            run_tournament(Tournament.from_dict(tiny()), out, progress=False)
        assert sorted(p.name for p in out.iterdir()) == [".marketsim.lock"]  # nothing written
    finally:
        holder.communicate("", timeout=60)  # releases the lock


HOLD_LOCK = """
import sys
from pathlib import Path
from marketsim.files import folder_lock
with folder_lock(Path(sys.argv[1])):
    print("held", flush=True)
    sys.stdin.read()
"""


# --------------------------------------------------------------------------- report


def test_report_shows_the_winner_first_with_every_figure(reference_run: Path) -> None:
    text = (reference_run / "report.md").read_text(encoding="utf-8")
    lines = [line for line in text.splitlines() if line.strip()]
    assert lines[0].startswith("# Tournament report: tiny_cup")
    assert lines[1].startswith("**Winner: `")
    assert "95%" in lines[1]  # the margin with its interval, on the first screen
    for section in (
        "## Ranking",
        "## Cross-play",
        "## By seat",
        "## Market welfare",
        "## Learning curves",
    ):
        assert section in text
    for png in ("ranking.png", "crossplay.png", "seats.png", "welfare.png", "learning.png"):
        assert (reference_run / png).stat().st_size > 5_000
        assert f"]({png})" in text
    page = (reference_run / "report.html").read_text(encoding="utf-8")
    assert page.count('src="data:image/png;base64,') == 5
    assert '.png"' not in page  # self-contained: no file references
    assert "<strong>Winner:" in page


def test_ranking_pairs_days_and_counts_wins() -> None:
    from marketsim.lab.tournament.standings import standings

    config = {
        "entrants": {"a": {"agent": "x"}, "b": {"agent": "y"}, "ref": {"agent": "z"}},
        "reference": "ref",
    }
    rows = []
    for seed in (0, 1):
        for day in (0, 1, 2):
            base = 100.0 + 10 * seed + day  # the day's demand, shared by all entrants
            for entrant, edge in (("a", 5.0), ("b", -1.0), ("ref", 0.0)):
                rows.append(
                    {
                        "entrant": entrant,
                        "seat": "platform_1",
                        "background": "low",
                        "seed": seed,
                        "episode": day,
                        "focal_revenue": base + edge,
                    }
                )
    results = pd.DataFrame(rows)
    table = {s.entrant: s for s in standings(results, config)}
    assert [s.entrant for s in standings(results, config)] == ["a", "ref", "b"]
    # A constant paired difference: the interval has zero width around it.
    a = table["a"].vs_reference
    assert (a.mean, a.low, a.high, a.n) == (5.0, 5.0, 5.0, 6)
    assert table["b"].vs_reference.mean == pytest.approx(-1.0)
    assert table["ref"].vs_reference is None
    assert (table["a"].matches_won, table["a"].slots) == (2, 2)
    assert table["b"].matches_won == 0 and table["b"].beats_reference == 0


# --------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("change", "path", "words"),
    [
        (lambda d: d.update(entrantz=d.pop("entrants")), "entrantz", "did you mean 'entrants'"),
        (
            lambda d: d.update(backgrounds={"mix": "alway"}),
            "backgrounds.mix",
            "unknown entrant 'alway'; did you mean 'always'",
        ),
        (lambda d: d.update(seats=[]), "seats", "at least one platform"),
        (
            lambda d: d.update(seats=["platform_1", "platform_7"]),
            "seats[1]",
            "unknown platform 'platform_7'",
        ),
        (lambda d: d.update(seeds=[0, 1, 0]), "seeds[2]", "duplicate seed 0"),
        (lambda d: d.update(eval_episodes="2"), "eval_episodes", "must be an integer"),
        (
            lambda d: d["entrants"]["pi"].update(train_episodez=3),
            "entrants.pi.train_episodez",
            "did you mean 'train_episodes'",
        ),
        (
            lambda d: d["entrants"]["pi"]["params"].update(batch_sise=3),
            "entrants.pi.params.batch_sise",
            "did you mean 'batch_size'",
        ),
        (
            lambda d: d["backgrounds"]["low"]["params"].update(ratio=1.5),
            "backgrounds.low.params.ratio",
            "[0, 1]",
        ),
        (
            lambda d: d["entrants"]["always"].update(train_episodes=3),
            "entrants.always.train_episodes",
            "does not learn",
        ),
        (
            lambda d: d.update(backgrounds={"trained": "pi"}),
            "backgrounds.trained",
            "does not train",
        ),
        (lambda d: d["market"].update(horizon=0), "market.horizon", ">= 1"),
        (lambda d: d.update(reference="nobody"), "reference", "unknown entrant 'nobody'"),
        (lambda d: d.pop("seeds"), "seeds", "missing"),
        (lambda d: d.update(seeds="0-x"), "seeds", "seeds must read like 0-4 or 0,3,7, got '0-x'"),
        (lambda d: d.update(name=".."), "name", "(a letter or digit first), got '..'"),
        (
            lambda d: d["entrants"].update({"a b": {"agent": "always_accept"}}),
            "entrants.a b",
            "must be a name of letters, digits",
        ),
        (
            lambda d: d["entrants"].update({"a__b": {"agent": "always_accept"}}),
            "entrants.a__b",
            "must not hold '__'",
        ),
        (
            lambda d: d["backgrounds"].update({"-x": {"agent": "always_accept"}}),
            "backgrounds.-x",
            "a letter or digit first",
        ),
    ],
)
def test_invalid_tournaments_name_the_field(change: Any, path: str, words: str) -> None:
    data = copy.deepcopy(tiny())
    change(data)
    with pytest.raises(TournamentError) as caught:
        Tournament.from_dict(data)
    assert caught.value.field == path
    assert words in str(caught.value)


def test_seeds_are_read_as_an_experiment_or_run_reads_them() -> None:
    """One rule for a seed list (``schema.Seeds``): ``0-2`` is the list [0, 1, 2]."""
    assert Tournament.from_dict(tiny(seeds="0-1,5")).seeds == (0, 1, 5)
    assert Tournament.from_dict(tiny(seeds="0-1")) == Tournament.from_dict(tiny(seeds=[0, 1]))


def test_file_errors_and_defaults(tmp_path: Path) -> None:
    path = tmp_path / "cup.yaml"
    path.write_text("name: cup\nseeds: [0]\nseeds: [1]\n")
    with pytest.raises(TournamentError, match="duplicate key 'seeds'"):
        load_tournament(path)
    with pytest.raises(TournamentError, match="not found"):
        load_tournament(tmp_path / "missing.yaml")
    path.write_text(yaml.safe_dump(tiny(backgrounds=["always"])))
    loaded = load_tournament(path)
    assert loaded.reference == "always"  # the entrant named `always` by default
    assert loaded.backgrounds["always"].agent == "always_accept"  # a background by name
    assert Tournament.from_dict(loaded.to_dict()) == loaded  # resolved, and read back equal


def test_shipped_tournaments_load() -> None:
    for path in sorted((ROOT / "tournaments").glob("*.yaml")):
        tournament = load_tournament(path)
        assert tournament.matches(), path


# --------------------------------------------------------------------------- command line


def test_add_cli_wires_the_verb_and_errors_are_one_line(tmp_path: Path) -> None:
    parser = argparse.ArgumentParser(prog="marketsim")
    verbs = parser.add_subparsers(dest="command")
    add_cli(verbs)
    args = parser.parse_args(["tournament", "cup.yaml", "--workers", "2", "--backend", "ray"])
    assert args.handler is run_cli and args.workers == 2 and args.backend == "ray"

    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(tiny(seats=[])))
    result = subprocess.run(
        [sys.executable, "-m", "marketsim.lab.tournament", str(bad), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert lines == [f"marketsim: error: {bad}: seats: must list at least one platform"]
    assert not (tmp_path / "o").exists()


def test_ray_backend_without_ray_is_a_clear_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "cup.yaml"
    path.write_text(yaml.safe_dump(tiny()))
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    parser = argparse.ArgumentParser()
    add_cli(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["tournament", str(path), "--backend", "ray"])
    with pytest.raises(TournamentError, match=r"pip install 'marketsim\[ray\]'"):
        run_cli(args)


# --------------------------------------------------------------------------- several learners


def test_multi_learner_section_against_the_all_03_market(tmp_path: Path) -> None:
    from marketsim.lab.reports.learners import ACTION_PNG, REVENUE_PNG, multi_learner_section
    from marketsim.lab.rundir import platform_metrics, read_metrics
    from marketsim.lab.runs import run_scenario
    from marketsim.lab.scenario import Scenario, load_scenario

    for name, learners in (("two_learn", 2), ("all_learn", 5)):
        assert len(load_scenario(ROOT / "scenarios" / f"{name}.yaml").learners) == learners

    learner = {"agent": "pi_ddpg", "learn": True, "params": dict(TINY_LEARNER)}
    data = {
        "seed": 4,
        "market": {"horizon": 5},
        "platforms": {
            "platform_1": learner,
            "platform_2": learner,
            "default": {"agent": "fixed_ratio", "params": {"ratio": 0.3}},
        },
        "training": {"episodes": 3, "checkpoint_every": 0},
    }
    run = run_scenario(
        Scenario.from_dict({"name": "two", **data}),
        out_dir=tmp_path / "two",
        progress=False,
        report=False,
        evaluate=False,
    )
    text = multi_learner_section(run)
    assert text.startswith("## Several learners at once")
    assert (run / REVENUE_PNG).is_file() and (run / ACTION_PNG).is_file()

    # The baseline is the all-0.3 market on the same days: a run of that lineup agrees.
    data["platforms"] = {"default": {"agent": "fixed_ratio", "params": {"ratio": 0.3}}}
    base = run_scenario(
        Scenario.from_dict({"name": "base", **data}),
        out_dir=tmp_path / "base",
        progress=False,
        report=False,
        evaluate=False,
    )
    mine = platform_metrics(read_metrics(base), "platform_1")
    # 3 episodes: the "first" and "last" blocks are all of them.
    p1 = np.mean(mine["revenue"])
    table = {line.split(" | ")[0]: line for line in text.splitlines() if line.startswith("| ")}
    assert f"| {_fmt(p1)} | " in table["| **platform_1**"]
    service = np.mean(mine["service_rate"])
    assert f"against {100 * service:.1f}% in the all-0.3 market" in text

    # The run report carries the section for two learners, and not for one.
    from marketsim.lab.reports.run import write_report

    report = write_report(run).read_text(encoding="utf-8")
    assert report.count("## Several learners at once") == 1
    assert "## Several learners at once" not in write_report(base).read_text(encoding="utf-8")


def _fmt(value: float) -> str:
    return f"{value:,.1f}" if abs(value) >= 10 else f"{value:.3g}"


@pytest.mark.slow
@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_ctrl_c_on_the_command_keeps_finished_matches_and_the_rerun_completes(
    tmp_path: Path, sig: str
) -> None:
    import os
    import signal
    import time

    data = tiny(seeds=[0, 1, 2])
    # Long enough that the tournament is still running when the signal arrives (on a quiet
    # machine, 24-interval days let all 12 matches finish before it): the six learning
    # matches, played last, take ~15 s each on full days.
    data["market"]["horizon"] = 96
    data["entrants"]["pi"]["train_episodes"] = 3
    path = tmp_path / "cup.yaml"
    path.write_text(yaml.safe_dump(data))
    out = tmp_path / "out"
    command = [sys.executable, "-m", "marketsim.lab.tournament", str(path), "--out", str(out)]
    process = subprocess.Popen(
        [*command, "--workers", "1", "--no-progress"],
        stderr=subprocess.PIPE,
        text=True,
        # A child of a non-interactive shell may inherit SIGINT ignored; restore the default.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(list(out.glob(f"{MATCHES_DIR}/*.json"))) < 2:
        time.sleep(0.05)
    os.kill(process.pid, getattr(signal, sig))  # SIGTERM stops it as Ctrl-C does
    start = time.monotonic()
    _, stderr = process.communicate(timeout=600)
    # The matches in flight are abandoned, not finished: the command stops at once.
    assert time.monotonic() - start < 30
    assert process.returncode == 130, stderr
    assert "Traceback" not in stderr
    (line,) = stderr.strip().splitlines()
    assert "matches recorded" in line and "continue with: marketsim tournament" in line
    kept = len(list(out.glob(f"{MATCHES_DIR}/*.json")))
    assert 2 <= kept < 12

    finished = subprocess.run(
        [*command, "--workers", "2", "--no-progress"], capture_output=True, text=True, timeout=900
    )
    assert finished.returncode == 0, finished.stderr
    assert f"{kept} already recorded" in finished.stdout
    fresh = tmp_path / "fresh"
    run_tournament(load_tournament(path), fresh, workers=2, progress=False, report=False)
    assert results_text(out) == results_text(fresh)
