"""The lab's side of out-of-process agents: every agent is bound to its log before its first
day and closed when its run, evaluation or match ends, however it ends; faults are recorded
after every day (faults.csv, the count columns, match records, results.csv, the reports); a
resumed run binds and closes its restored agents the same way; a run of in-process agents
writes nothing new.

The agent is a fake (``Faulty``): an in-process ``agents.Agent`` that overrides the contract's
methods as ``agents.process.ProcessAgent`` does, so these tests need no child process."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest
from pydantic import Field

import agents
from agents.base import Agent, AgentParams, Fault, register
from marketsim.lab.evaluation import evaluate_run
from marketsim.lab.faults import FAULT_COLUMNS, FAULTS_FILE, LOGS_DIR, fault_summary, read_faults
from marketsim.lab.reports.faults import faults_section
from marketsim.lab.rundir import METRICS_FILE
from marketsim.lab.runs import resume_run, run_scenario
from marketsim.lab.scenario import Scenario
from marketsim.lab.tournament import Tournament, run_tournament
from marketsim.lab.tournament.matches import (
    MATCHES_DIR,
    RESULTS_FILE,
    TOURNAMENT_FAULT_COLUMNS,
    MatchRecord,
)
from marketsim.schema import Integer

KIND = "test_faults_fake"
HORIZON = 4


class FaultyParams(AgentParams):
    """The fake's parameters."""

    fault_every: Integer(0) = Field(2, description="fault at intervals t with t % this == 1")
    disqualify_after: Integer(0) = Field(0, description="disqualified after this many (0: never)")
    fail_on_day: Integer(-1) = Field(-1, description="raise in begin_episode of this day")


@register(KIND)
class Faulty(Agent):
    """Plays ratio 0.5, except at its faulted intervals: there it records a ``timeout`` fault
    and plays its fallback (the bound one, else always-accept), as a process agent does."""

    Params = FaultyParams
    made: ClassVar[list[Faulty]] = []

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.log_file: Path | None = None
        self.fallback: Agent | None = None
        self.binds = 0
        self.closes = 0
        self.days = 0  # days begun, kept in checkpoints
        self.restored_days: int | None = None
        self.faults: list[Fault] = []
        self.count = 0
        self.out = False
        self.t = 0
        Faulty.made.append(self)

    def bind(self, *, log_file: Path | None = None, fallback: Agent | None = None) -> None:
        self.binds += 1
        self.log_file = log_file
        self.fallback = fallback

    def begin_episode(self) -> None:
        if self.days == self.config.fail_on_day:
            raise RuntimeError("the fake fails on purpose")
        self.days += 1
        self.t = 0
        if self.log_file is not None:  # a process writes its stderr there
            with open(self.log_file, "a", encoding="utf-8") as fh:
                fh.write(f"day {self.days}\n")

    def act(self, obs: np.ndarray, explore: bool = False) -> np.ndarray:
        t, self.t = self.t, self.t + 1
        every = self.config.fault_every
        if not self.out and every and t % every == 1:
            self.count += 1
            self.faults.append(Fault("timeout", t, f"no reply at interval {t}"))
            limit = self.config.disqualify_after
            if limit and self.count >= limit:
                self.out = True
                self.faults.append(Fault("disqualified", -1, f"{self.count} faults"))
        if self.out or (every and t % every == 1):
            if self.fallback is not None:
                return self.fallback.act(obs)
            return self._constant(1.0)
        return self._constant(0.5)

    def pop_faults(self) -> list[Fault]:
        out, self.faults = self.faults, []
        return out

    @property
    def disqualified(self) -> bool:
        return self.out

    def close(self) -> None:
        self.closes += 1

    def checkpoint_state(self) -> dict[str, Any]:
        return {"days": self.days}

    def restore_state(self, saved: Any) -> None:
        self.days = self.restored_days = int(saved.state["days"])


@pytest.fixture(autouse=True)
def fresh() -> None:
    Faulty.made.clear()


def scenario(**faulty: Any) -> Scenario:
    return Scenario.from_dict(
        {
            "name": "faults_test",
            "seed": 3,
            "market": {"horizon": HORIZON},
            "focal": "platform_1",
            "platforms": {
                "platform_1": {"agent": KIND, "params": faulty},
                "default": {"agent": "fixed_ratio", "params": {"ratio": 0.3}},
            },
            "training": {"episodes": 2, "checkpoint_every": 1},
            "evaluation": {"episodes": 1},
        }
    )


def rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def played() -> list[Faulty]:
    """The fakes that played a day (scenario checks build one that never plays)."""
    return [a for a in Faulty.made if a.days or a.restored_days is not None]


# --------------------------------------------------------------------------- runs


def test_a_run_binds_logs_records_faults_and_closes(tmp_path: Path) -> None:
    run = run_scenario(scenario(), out_dir=tmp_path / "run", progress=False, report=False)
    (fake,) = played()
    assert fake.binds == 1 and fake.closes == 1
    assert fake.log_file == run / LOGS_DIR / "platform_1.stderr.log"
    assert fake.log_file.read_text() == "day 1\nday 2\n"
    # Intervals 1 and 3 of each of the 2 days (horizon 4), in the order played.
    faults = rows(run / FAULTS_FILE)
    assert list(faults[0]) == list(FAULT_COLUMNS)
    assert [(r["phase"], r["day"], r["platform"], r["interval"], r["kind"]) for r in faults] == [
        ("train", str(day), "platform_1", str(t), "timeout") for day in (0, 1) for t in (1, 3)
    ]
    assert faults[0]["message"] == "no reply at interval 1"
    metrics = rows(run / METRICS_FILE)
    assert {r["platform"]: r["faults"] for r in metrics if r["episode"] == "1"} == {
        "platform_1": "2",
        **{f"platform_{k}": "0" for k in range(2, 6)},
    }
    section = "\n".join(faults_section(read_faults(run)))
    assert "## Faults" in section and "train day 0, interval 1: no reply at interval 1" in section
    assert "| `platform_1` | timeout | 4 | train 4 |" in section
    assert faults_section(read_faults(tmp_path)) == []  # no faults.csv: no section


@pytest.mark.slow
def test_the_run_report_has_a_faults_section_only_with_faults(tmp_path: Path) -> None:
    run = run_scenario(scenario(disqualify_after=3), out_dir=tmp_path / "run", progress=False)
    report = (run / "report.md").read_text()
    assert "## Faults" in report and "| `platform_1` | disqualified | 1 | train 1 |" in report
    assert "- `platform_1`: train day 1: 3 faults" in report
    data = scenario().to_dict()
    data["platforms"]["platform_1"] = {"agent": "fixed_ratio", "params": {"ratio": 0.5}}
    other = run_scenario(Scenario.from_dict(data), out_dir=tmp_path / "other", progress=False)
    assert "Faults" not in (other / "report.md").read_text()


def test_a_run_of_in_process_agents_writes_no_fault_file_log_or_column(tmp_path: Path) -> None:
    data = scenario().to_dict()
    data["platforms"]["platform_1"] = {"agent": "fixed_ratio", "params": {"ratio": 0.5}}
    run = run_scenario(
        Scenario.from_dict(data), out_dir=tmp_path / "run", progress=False, report=False
    )
    evaluate_run(run, episodes=1, progress=False)
    assert not (run / FAULTS_FILE).exists() and not (run / LOGS_DIR).exists()
    assert "faults" not in rows(run / METRICS_FILE)[0]
    assert "faults" not in rows(run / "evaluation.csv")[0]


def test_the_fallback_plays_the_faulted_intervals(tmp_path: Path) -> None:
    """The fake's faulted intervals are always-accept's (its default fallback): its day
    equals that of a rule that plays 0.5 and 1 at those intervals. Checked through the
    match rate of interval 1 against a fake that never faults."""
    never = run_scenario(
        scenario(fault_every=0), out_dir=tmp_path / "a", progress=False, report=False
    )
    faulty = run_scenario(scenario(), out_dir=tmp_path / "b", progress=False, report=False)
    a, b = np.load(never / "traces.npz"), np.load(faulty / "traces.npz")
    assert np.array_equal(a["focal_action"][0], b["focal_action"][0])  # interval 0: 0.5
    assert np.all(b["focal_action"][1] == 1.0) and np.all(a["focal_action"][1] == 0.5)


@register(KIND + "_learner")
class FaultyLearner(Faulty):
    """The fake as a learning platform (it learns nothing: ``observe`` is the base's)."""

    learns = True


def test_a_learning_run_binds_and_records_every_copy_of_a_rival(tmp_path: Path) -> None:
    """A rival of a learner plays three times: in the training lineup, on the always-accept
    reference days, and in the evaluation; each copy has its log, its faults and its close."""
    data = scenario(fault_every=0).to_dict()
    data["platforms"]["platform_1"] = {
        "agent": KIND + "_learner",
        "learn": True,
        "params": {"fault_every": 0},
    }
    data["platforms"]["platform_2"] = {"agent": KIND}
    data["training"]["episodes"] = 1
    run = run_scenario(
        Scenario.from_dict(data), out_dir=tmp_path / "run", progress=False, report=False
    )
    names = [
        "platform_1.evaluation.stderr.log",
        "platform_1.stderr.log",
        "platform_2.evaluation.stderr.log",
        "platform_2.reference.stderr.log",
        "platform_2.stderr.log",
    ]
    copies = [a for a in played() if a.log_file is not None]
    assert sorted(a.log_file.name for a in copies) == names
    assert sorted(p.name for p in (run / LOGS_DIR).iterdir()) == names  # each wrote its log
    assert all(a.closes == 1 for a in copies)
    faults = read_faults(run)
    assert faults.groupby("phase", sort=False).size().to_dict() == {
        "train": 2,  # the rival's intervals 1 and 3
        "reference": 2,  # its copy on the reference day
        "eval": 8,  # and in the evaluation, while each of 4 policies holds platform_1's seat
    }
    assert set(faults["platform"]) == {"platform_2"}
    evaluation = rows(run / "evaluation.csv")
    assert {r["faults"] for r in evaluation} == {"0"}  # the seat's own faults: none


def test_a_run_over_seeds_gives_every_seed_its_logs_and_faults(tmp_path: Path) -> None:
    from marketsim.lab.rundir import seed_dir
    from marketsim.lab.seed_runs import run_seeds

    out = tmp_path / "seeds"
    run_seeds(scenario(), [0, 1], out_dir=out, progress=False, report=False)
    assert sorted(a.log_file for a in played()) == [
        seed_dir(out, s) / LOGS_DIR / "platform_1.stderr.log" for s in (0, 1)
    ]
    assert [a.closes for a in played()] == [1, 1]
    for s in (0, 1):
        assert len(rows(seed_dir(out, s) / FAULTS_FILE)) == 4


def test_a_run_that_fails_closes_its_agents(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError, match="on purpose"):
        run_scenario(scenario(fail_on_day=1), out_dir=tmp_path / "run", progress=False)
    (fake,) = played()
    assert fake.closes == 1
    assert len(rows(tmp_path / "run" / FAULTS_FILE)) == 2  # day 0's, written as it finished


def test_an_interrupted_run_closes_its_agents(tmp_path: Path, monkeypatch) -> None:
    from marketsim.lab import runner as runner_module
    from marketsim.lab.signals import RunInterrupted

    real = runner_module._Record.episode_done

    def interrupt(self: Any, results: Any) -> None:
        real(self, results)
        raise KeyboardInterrupt

    monkeypatch.setattr(runner_module._Record, "episode_done", interrupt)
    with pytest.raises(RunInterrupted):
        run_scenario(scenario(), out_dir=tmp_path / "run", progress=False, report=False)
    assert [a.closes for a in played()] == [1]


def test_a_resumed_run_restores_binds_and_closes_the_agent(tmp_path: Path) -> None:
    data = scenario().to_dict()
    data["training"]["episodes"] = 1
    run = run_scenario(
        Scenario.from_dict(data), out_dir=tmp_path / "run", progress=False, report=False
    )
    Faulty.made.clear()
    outcome = resume_run(run, episodes=2, progress=False, report=False)
    assert outcome.resumed_from == 1 and outcome.played == 1
    (fake,) = played()
    assert fake.restored_days == 1 and fake.days == 2  # the checkpoint's count survived
    assert fake.binds == 1 and fake.closes == 1
    assert fake.log_file == run / LOGS_DIR / "platform_1.stderr.log"
    assert [r["day"] for r in rows(run / FAULTS_FILE)] == ["0", "0", "1", "1"]


def test_resume_cuts_back_the_faults_of_episodes_after_the_checkpoint(tmp_path: Path) -> None:
    from marketsim.lab.faults import FaultLog

    log = FaultLog(tmp_path / FAULTS_FILE)
    row = {"platform": "p", "interval": 1, "kind": "timeout", "message": "m"}
    log.append([{**row, "phase": "train", "day": d} for d in range(3)])
    log.append([{**row, "phase": "eval", "day": 0, "seat": "p", "policy": "scenario"}])
    log.cut_back(2)
    assert [(r["phase"], r["day"]) for r in rows(log.path)] == [
        ("train", "0"),
        ("train", "1"),
        ("eval", "0"),
    ]
    log.replace_evaluation([])
    log.cut_back(0)
    assert not log.path.exists()  # no fault left: no file, as a run without faults


def test_evaluate_records_the_days_faults_beside_evaluation_csv(tmp_path: Path) -> None:
    run = run_scenario(scenario(), out_dir=tmp_path / "run", progress=False, report=False)
    Faulty.made.clear()
    evaluate_run(run, episodes=2, progress=False)
    # The seat is the focal platform (nobody learns): the fake, then three rules in its seat.
    (fake,) = played()
    assert fake.closes == 1
    assert fake.log_file == run / LOGS_DIR / "platform_1.evaluation.stderr.log"
    evaluation = rows(run / "evaluation.csv")
    assert {(r["policy"], r["faults"]) for r in evaluation} == {
        ("scenario", "2"),
        ("always_accept", "0"),
        ("fixed_ratio_0.3", "0"),
        ("threshold", "0"),
    }
    faults = read_faults(run)
    assert list(faults.columns) == list(FAULT_COLUMNS)
    mine = faults[faults["phase"] == "eval"]
    assert list(zip(mine["day"], mine["policy"], mine["interval"], strict=True)) == [
        (0, "scenario", 1),
        (0, "scenario", 3),
        (1, "scenario", 1),
        (1, "scenario", 3),
    ]
    assert (faults["phase"] == "train").sum() == 4  # the training's rows are kept
    evaluate_run(run, episodes=1, progress=False)  # a new evaluation replaces its rows
    again = read_faults(run)
    assert list(again["phase"]) == ["train"] * 4 + ["eval"] * 2


# --------------------------------------------------------------------------- tournaments


@pytest.fixture
def inline(monkeypatch: pytest.MonkeyPatch) -> list[Any]:
    """Matches played in this process, where the fake is registered (a worker would not know
    its kind); returns the calls made, to check what a worker is given."""
    from marketsim.lab.tournament import play

    calls: list[Any] = []

    def run_tasks(tasks: Any, on_result: Any, **_: Any) -> None:
        for task in tasks:
            calls.append(task)
            on_result(task.key, task.function(*task.args))

    monkeypatch.setattr(play, "run_tasks", run_tasks)
    return calls


def tournament(**faulty: Any) -> Tournament:
    return Tournament.from_dict(
        {
            "name": "faulty_cup",
            "market": {"horizon": HORIZON},
            "entrants": {
                "always": {"agent": "always_accept"},
                "bot": {"agent": KIND, "params": faulty},
            },
            "seats": ["platform_1"],
            "backgrounds": {"low": {"agent": "fixed_ratio", "params": {"ratio": 0.3}}},
            "seeds": [0],
            "eval_episodes": 2,
        }
    )


def test_a_match_records_the_entrants_faults_in_results_and_the_report(
    tmp_path: Path, inline: list[Any]
) -> None:
    out = tmp_path / "cup"
    outcome = run_tournament(
        tournament(disqualify_after=3), out, workers=1, progress=False, report=False
    )
    assert outcome.played == 2 and not outcome.failed
    # A worker is told the match's log folder (absolute: its working folder may differ).
    assert [call.args[2] for call in inline] == [
        out.absolute() / LOGS_DIR / m
        for m in ("always__platform_1__low__0", "bot__platform_1__low__0")
    ]
    results = rows(out / RESULTS_FILE)
    by = {(r["entrant"], r["episode"]): r for r in results}
    assert by["always", "0"]["focal_faults"] == "0"
    assert by["always", "0"]["focal_disqualified"] == "False"
    # Day 0: faults at intervals 1 and 3; day 1: the third fault disqualifies it.
    assert [by["bot", d]["focal_faults"] for d in "01"] == ["2", "2"]
    assert [by["bot", d]["focal_disqualified"] for d in "01"] == ["False", "True"]
    faults = rows(out / FAULTS_FILE)
    assert list(faults[0]) == list(TOURNAMENT_FAULT_COLUMNS)
    assert [(r["match"], r["day"], r["interval"], r["kind"]) for r in faults] == [
        ("bot__platform_1__low__0", "0", "1", "timeout"),
        ("bot__platform_1__low__0", "0", "3", "timeout"),
        ("bot__platform_1__low__0", "1", "1", "timeout"),
        ("bot__platform_1__low__0", "1", "-1", "disqualified"),
    ]
    record = MatchRecord.from_json((out / MATCHES_DIR / "bot__platform_1__low__0.json").read_text())
    assert len(record.faults) == 4
    always = (out / MATCHES_DIR / "always__platform_1__low__0.json").read_text()
    assert '"faults"' not in always  # a record without faults is as before
    assert (out / LOGS_DIR / "bot__platform_1__low__0" / "platform_1.stderr.log").is_file()
    assert not (out / LOGS_DIR / "always__platform_1__low__0").exists()


@pytest.mark.slow
def test_the_tournament_report_lists_each_entrants_faults(
    tmp_path: Path, inline: list[Any]
) -> None:
    out = tmp_path / "cup"
    run_tournament(tournament(disqualify_after=3), out, workers=1, progress=False)
    for name in ("report.md", "report.html"):
        report = (out / name).read_text()
        assert "Faults" in report and "disqualified 1" in report
    assert "| `bot` | 4 | timeout 3, disqualified 1 | 1 of 1 |" in (out / "report.md").read_text()
    assert "`always`" not in (out / "report.md").read_text().split("## Faults")[1].split("##")[0]


def test_a_match_binds_the_seats_background_as_fallback_and_closes_all(tmp_path: Path) -> None:
    from marketsim.lab.tournament import play_match

    t = tournament()
    (match,) = [m for m in t.matches() if m.entrant == "bot"]
    record = play_match(t, match, tmp_path / "logs")
    (fake,) = played()
    assert fake.closes == 1 and fake.binds == 1
    assert fake.fallback is not None and fake.fallback.kind == "fixed_ratio"
    assert fake.fallback.config.ratio == 0.3
    assert [r["focal_faults"] for r in record.result_rows()] == [2, 2]


def test_a_match_that_fails_closes_its_agents(tmp_path: Path) -> None:
    from marketsim.lab.tournament import play_match

    t = tournament(fail_on_day=1)
    (match,) = [m for m in t.matches() if m.entrant == "bot"]
    with pytest.raises(RuntimeError, match="on purpose"):
        play_match(t, match, None)
    assert [a.closes for a in played()] == [1]


def test_a_tournament_of_in_process_agents_writes_no_faults(
    tmp_path: Path, inline: list[Any]
) -> None:
    data = tournament().to_dict()
    data["entrants"]["bot"] = {"agent": "fixed_ratio", "params": {"ratio": 0.5}}
    out = tmp_path / "cup"
    run_tournament(Tournament.from_dict(data), out, workers=1, progress=False, report=False)
    assert not (out / FAULTS_FILE).exists() and not (out / LOGS_DIR).exists()
    assert {r["focal_faults"] for r in rows(out / RESULTS_FILE)} == {"0"}
    assert '"faults"' not in (out / MATCHES_DIR / "bot__platform_1__low__0.json").read_text()


def test_an_old_record_without_faults_reads_as_no_faults() -> None:
    record = MatchRecord.from_json(
        '{"version": 1, "match": {"entrant": "e", "seat": "s", "background": "b", "seed": 0},'
        ' "rows": [{"episode": 0}], "training": [], "seconds": 1.0}'
    )
    assert record.faults == []
    assert record.result_rows() == [{"episode": 0, "focal_faults": 0, "focal_disqualified": False}]


def test_close_agents_closes_every_agent_even_if_one_raises() -> None:
    from marketsim.lab.faults import close_agents

    class Broken:
        def close(self) -> None:
            raise OSError("cannot")

    env_space = agents.make("always_accept", *_spaces())
    fake = Faulty(*_spaces())
    with pytest.raises(OSError, match="cannot"):
        close_agents([Broken(), fake, env_space, fake])
    assert fake.closes == 1  # once, though listed twice


def _spaces() -> tuple[Any, Any]:
    from gymnasium import spaces

    box = spaces.Box(0.0, 1.0, (3,), np.float32)
    return box, box


def test_the_docs_name_every_fault_column() -> None:
    from marketsim.lab.tournament.matches import FOCAL_FAULT_COLUMNS

    docs = Path(__file__).parents[1] / "docs"
    outputs = (docs / "outputs.md").read_text()
    section = outputs[outputs.index("## faults.csv") : outputs.index("## report.md")]
    assert [c for c in FAULT_COLUMNS if f"`{c}`" not in section] == []
    tournaments = (docs / "tournaments.md").read_text()
    named = [*TOURNAMENT_FAULT_COLUMNS, *FOCAL_FAULT_COLUMNS]
    assert [c for c in named if f"`{c}`" not in tournaments] == []
    guide = (docs / "agents.md").read_text()
    assert all(f"`{c}`" in guide for c in (*FOCAL_FAULT_COLUMNS, FAULTS_FILE))


def test_the_command_warns_of_a_run_with_faults_in_one_line(tmp_path: Path) -> None:
    run = tmp_path / "run"
    run.mkdir()
    assert fault_summary(run) is None  # no faults.csv: a clean run, no warning
    (run / FAULTS_FILE).write_text(
        "phase,day,seat,policy,platform,interval,kind,message\n"
        "train,0,,,platform_1,-1,start,closed its output: exited with code 2\n"
        "train,0,,,platform_1,-1,disqualified,did not start: the fallback plays the rest\n"
        "eval,1,platform_1,own,platform_3,7,timeout,no answer in time\n"
    )
    assert fault_summary(run) == (
        "3 fault(s) of out-of-process agents (platform_1: start 1, disqualified 1; platform_3: "
        f"timeout 1); their intervals were played by a fallback: see {run / FAULTS_FILE} and "
        f"{run / 'logs'}/"
    )
