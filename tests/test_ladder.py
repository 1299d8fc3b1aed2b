"""A folder of submissions is a ladder: discovery, the entrants' names and agent.yaml errors,
the folder hash in results.csv, and reruns that add, change or remove a folder."""

from __future__ import annotations

import argparse
import csv
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

from marketsim.lab.tournament import Tournament, TournamentError, load_tournament, run_tournament
from marketsim.lab.tournament.cli import add_cli
from marketsim.lab.tournament.ladder import folder_hash, short
from marketsim.lab.tournament.matches import MATCHES_DIR, RESULTS_FILE, TOURNAMENT_FILE

ROOT = Path(__file__).parents[1]
HALF = {"agent": "fixed_ratio", "params": {"ratio": 0.5}}
QUARTER = {"agent": "fixed_ratio", "params": {"ratio": 0.25}}


def write_ladder(root: Path, entrants: dict[str, Any]) -> Path:
    """``root/subs/<name>/agent.yaml`` per entrant, a folder without one (``notes``) and a
    dot-folder with one (skipped), and ``root/cup.yaml`` with ``entrants_from: subs``: one
    seat, a background spec and one named after the ladder's ``half``, one seed, one day of
    4 intervals, so a match takes a fraction of a second."""
    subs = root / "subs"
    for name, spec in entrants.items():
        (subs / name).mkdir(parents=True, exist_ok=True)
        (subs / name / "agent.yaml").write_text(yaml.safe_dump(spec))
    (subs / "notes").mkdir(parents=True, exist_ok=True)
    (subs / "notes" / "README.md").write_text("no agent.yaml here\n")
    (subs / ".hidden").mkdir(exist_ok=True)
    (subs / ".hidden" / "agent.yaml").write_text(yaml.safe_dump(HALF))
    cup = {
        "name": "ladder_cup",
        "market": {"profile": "beijing", "horizon": 4},
        "entrants": {"always": {"agent": "always_accept"}},
        "entrants_from": "subs",
        "seats": ["platform_1"],
        "backgrounds": {"low": {"agent": "fixed_ratio", "params": {"ratio": 0.3}}, "half": "half"},
        "seeds": [0],
        "eval_episodes": 1,
    }
    (root / "cup.yaml").write_text(yaml.safe_dump(cup, sort_keys=False))
    return root / "cup.yaml"


def read_rows(out: Path) -> list[dict[str, str]]:
    with open(out / RESULTS_FILE, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def play(path: Path, out: Path, **options: Any) -> tuple[Any, list[str]]:
    """Run the ladder into ``out`` (one worker); the outcome and the keys played."""
    keys: list[str] = []
    options.setdefault("report", False)
    outcome = run_tournament(
        path,
        out,
        workers=1,
        progress=False,
        on_record=lambda record: keys.append(record.match.key),
        **options,
    )
    return outcome, keys


@pytest.fixture(scope="module")
def played(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The ladder ``half`` and ``quarter`` beside the file's ``always``, played without its
    report: 3 entrants x 2 backgrounds = 6 matches."""
    root = tmp_path_factory.mktemp("ladder")
    path = write_ladder(root, {"half": HALF, "quarter": QUARTER})
    outcome, keys = play(path, root / "out")
    assert outcome.played == 6 and not outcome.failed
    return root


@pytest.fixture
def copy(played: Path, tmp_path: Path) -> Path:
    """A copy of the played ladder and its folder of results, to change."""
    shutil.copytree(played, tmp_path / "copy")
    root = tmp_path / "copy"
    text = (root / "out" / TOURNAMENT_FILE).read_text().replace(str(played), str(root))
    (root / "out" / TOURNAMENT_FILE).write_text(text)  # the recorded folders, moved too
    return root


# --------------------------------------------------------------------------- discovery


def test_folders_with_an_agent_yaml_are_entrants_after_the_files(tmp_path: Path) -> None:
    path = write_ladder(tmp_path, {"quarter": QUARTER, "half": HALF})
    cup = load_tournament(path)
    assert list(cup.entrants) == ["always", "half", "quarter"]  # the file's, then by name
    half = cup.entrants["half"]
    assert half.folder == tmp_path / "subs" / "half"
    assert half.spec.params["ratio"] == 0.5
    assert half.source_hash == folder_hash(half.folder) and len(half.source_hash) == 64
    assert cup.entrants["always"].folder is None and cup.entrants["always"].source_hash == ""
    assert cup.entrants_from == tmp_path / "subs"
    assert cup.ignored_folders == (tmp_path / "subs" / "notes",)  # .hidden is not listed
    assert cup.backgrounds["half"] == half.spec  # a background named after a ladder entrant
    assert cup.background_entrants == {"half": "half"}
    # The resolved form lists the ladder apart, with folders and hashes; it reads back equal.
    data = cup.to_dict()
    assert list(data["entrants"]) == ["always"]
    assert data["ladder"]["half"]["hash"] == half.source_hash
    assert Tournament.from_dict(data) == cup
    del data["entrants_from"]  # the record alone is not a key of a tournament file
    with pytest.raises(TournamentError, match="^ladder: unknown key 'ladder'"):
        Tournament.from_dict(data)


def test_an_agent_yaml_resolves_its_paths_against_its_own_folder(tmp_path: Path) -> None:
    path = write_ladder(tmp_path, {"saved": {**HALF, "checkpoint": "model"}, "half": HALF})
    where = tmp_path / "subs" / "saved" / "model"
    assert load_tournament(path).not_entered == {
        "saved": f"entrants_from: subs/saved/agent.yaml: checkpoint: checkpoint not found: {where}"
    }


def test_the_folder_hash_covers_names_and_contents_but_not_caches(tmp_path: Path) -> None:
    folder = tmp_path / "bot"
    (folder / "lib").mkdir(parents=True)
    (folder / "agent.yaml").write_text("agent: always_accept\n")
    (folder / "lib" / "rule.py").write_text("RATIO = 1\n")
    first = folder_hash(folder)
    (folder / "__pycache__").mkdir()
    (folder / "__pycache__" / "rule.pyc").write_bytes(b"\0compiled")
    (folder / ".state").mkdir()
    (folder / ".state" / "episode").write_text("3\n")  # a bot's run-time state
    assert folder_hash(folder) == first
    (folder / "lib" / "rule.py").write_text("RATIO = 0\n")
    second = folder_hash(folder)
    assert second != first
    (folder / "lib" / "rule.py").rename(folder / "lib" / "rules.py")  # same bytes, new name
    assert folder_hash(folder) not in (first, second)


@pytest.mark.parametrize(
    "folder, problem",
    [
        ("bad name", "subs/bad name/agent.yaml: the folder's name is the entrant's name: must"),
        (
            "two__parts",
            "subs/two__parts/agent.yaml: the folder's name is the entrant's name: "
            "must not hold '__'",
        ),
        ("always", "subs/always/agent.yaml: entrant 'always' is also in entrants"),
    ],
)
def test_a_folder_name_that_cannot_be_an_entrant_is_not_entered(
    tmp_path: Path, folder: str, problem: str
) -> None:
    path = write_ladder(tmp_path, {folder: HALF, "half": HALF})
    tournament = load_tournament(path)
    assert tournament.entrants["half"].folder is not None
    assert folder not in tournament.entrants or tournament.entrants[folder].folder is None
    assert tournament.not_entered[folder].startswith(f"entrants_from: {problem}")
    assert "\n" not in tournament.not_entered[folder]


def test_a_missing_or_empty_ladder_is_an_error(tmp_path: Path) -> None:
    path = write_ladder(tmp_path, {"half": HALF})
    data = yaml.safe_load(path.read_text())
    with pytest.raises(TournamentError, match=r"^entrants_from: folder not found: .*elsewhere$"):
        Tournament.from_dict({**data, "entrants_from": "elsewhere"}, base_dir=tmp_path)
    (tmp_path / "empty").mkdir()
    low = {"low": data["backgrounds"]["low"]}
    alone = {**data, "entrants": {}, "entrants_from": "empty", "backgrounds": low}
    with pytest.raises(TournamentError, match="^entrants_from: must name at least one entrant$"):
        Tournament.from_dict(alone, base_dir=tmp_path)


@pytest.mark.parametrize(
    "content, problem",
    [
        ("agent: fixed_ratio\nparams: {rato: 0.5}\n", "params.rato: unknown key 'rato'; did you"),
        ("agent: fixed_ratio\nseats: 2\n", "seats: unknown key 'seats'"),
        ("agent: fixed_ratio\ntrain_episodes: 3\n", "train_episodes: 3 training days, but"),
        ("- fixed_ratio\n", "must be a mapping (an entrant spec), got a list"),
        ("agent: [fixed_ratio\n", "invalid YAML at line"),
    ],
)
def test_a_bad_agent_yaml_is_not_entered_with_its_file_and_field(
    tmp_path: Path, content: str, problem: str
) -> None:
    path = write_ladder(tmp_path, {"half": HALF, "bad": HALF})
    (tmp_path / "subs" / "bad" / "agent.yaml").write_text(content)
    tournament = load_tournament(path)
    assert list(tournament.not_entered) == ["bad"] and "bad" not in tournament.entrants
    text = tournament.not_entered["bad"]
    assert text.startswith("entrants_from: ") and "\n" not in text
    assert "subs/bad/agent.yaml: " in text and problem in text


def test_a_ladder_of_broken_submissions_alone_is_an_error(tmp_path: Path) -> None:
    path = write_ladder(tmp_path, {"bad": {**HALF, "params": {"ratio": 1.5}}})
    data = yaml.safe_load(path.read_text())
    low = {"low": data["backgrounds"]["low"]}
    alone = {**data, "entrants": {}, "backgrounds": low}
    with pytest.raises(TournamentError, match="^entrants_from: must name at least one entrant$"):
        Tournament.from_dict(alone, base_dir=tmp_path)


@pytest.mark.slow  # a tournament through the command: ~12 s, most of it the worker's start
def test_a_broken_submission_is_a_warning_and_the_others_play(tmp_path: Path) -> None:
    path = write_ladder(tmp_path, {"half": HALF, "greedy": {**HALF, "params": {"ratio": 1.5}}})
    out = tmp_path / "out"
    result = subprocess.run(
        [sys.executable, "-m", "marketsim", "tournament", str(path), "--out", str(out)]
        + ["--no-progress", "--workers", "1"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    assert (
        "marketsim: warning: not entered: entrants_from: subs/greedy/agent.yaml: params.ratio: "
        "must lie in [0, 1], got 1.5"
    ) in result.stderr.splitlines()
    recorded = yaml.safe_load((out / "tournament.yaml").read_text())
    assert "greedy" in recorded["not_entered"] and "greedy" not in recorded["ladder"]
    assert "greedy" not in (out / "results.csv").read_text()


def test_the_command_takes_replay_changed() -> None:
    parser = argparse.ArgumentParser(prog="marketsim")
    add_cli(parser.add_subparsers(dest="command"))
    assert parser.parse_args(["tournament", "cup.yaml", "--replay-changed"]).replay_changed
    assert not parser.parse_args(["tournament", "cup.yaml"]).replay_changed


# --------------------------------------------------------------------------- results


def test_results_carry_each_ladder_entrants_folder_hash(played: Path) -> None:
    rows = read_rows(played / "out")
    hashes = {r["entrant"]: r["entrant_hash"] for r in rows}
    assert hashes == {
        "always": "",  # an entrant of the file: its spec is in tournament.yaml
        "half": folder_hash(played / "subs" / "half"),
        "quarter": folder_hash(played / "subs" / "quarter"),
    }
    recorded = yaml.safe_load((played / "out" / TOURNAMENT_FILE).read_text())
    assert recorded["ladder"]["quarter"]["hash"] == hashes["quarter"]
    assert recorded["entrants_from"] == str(played / "subs")


# --------------------------------------------------------------------------- reruns


def test_a_rerun_with_one_more_folder_plays_only_its_matches(copy: Path) -> None:
    before = read_rows(copy / "out")
    (copy / "subs" / "tenth").mkdir()
    (copy / "subs" / "tenth" / "agent.yaml").write_text(
        "agent: fixed_ratio\nparams: {ratio: 0.1}\n"
    )
    outcome, keys = play(copy / "cup.yaml", copy / "out")
    assert outcome.recorded_before == 6 and outcome.played == 2  # its 2 backgrounds x 1 seed
    assert sorted(keys) == ["tenth__platform_1__half__0", "tenth__platform_1__low__0"]
    assert outcome.ladder.added == ["tenth"]
    after = read_rows(copy / "out")
    assert [r for r in after if r["entrant"] != "tenth"] == before  # the recorded ones kept
    assert {r["entrant"] for r in after} == {"always", "half", "quarter", "tenth"}
    again, keys = play(copy / "cup.yaml", copy / "out")
    assert again.played == 0 and not again.ladder  # nothing new, nothing changed


def test_a_changed_folder_stops_the_rerun_until_replayed(copy: Path) -> None:
    old = folder_hash(copy / "subs" / "half")
    (copy / "subs" / "quarter" / ".state").mkdir()
    (copy / "subs" / "quarter" / ".state" / "day").write_text("1\n")  # not a change
    (copy / "subs" / "half" / "agent.yaml").write_text(
        yaml.safe_dump({**HALF, "params": {"ratio": 0.6}})
    )
    new = folder_hash(copy / "subs" / "half")
    records = sorted((copy / "out" / MATCHES_DIR).iterdir())
    with pytest.raises(TournamentError) as err:
        play(copy / "cup.yaml", copy / "out")
    text = str(err.value)
    assert f"'half' hash {short(old)} recorded, {short(new)} now" in text
    assert "--replay-changed" in text and "(4 in all)" in text and "\n" not in text
    assert sorted((copy / "out" / MATCHES_DIR).iterdir()) == records  # nothing touched

    outcome, keys = play(copy / "cup.yaml", copy / "out", replay_changed=True)
    # Its own matches, and the others' against the background named after it.
    assert sorted(keys) == [
        "always__platform_1__half__0",
        "half__platform_1__half__0",
        "half__platform_1__low__0",
        "quarter__platform_1__half__0",
    ]
    assert outcome.ladder.changed == {"half": (old, new)}
    rows = read_rows(copy / "out")
    assert {r["entrant_hash"] for r in rows if r["entrant"] == "half"} == {new}
    assert (
        yaml.safe_load((copy / "out" / TOURNAMENT_FILE).read_text())["ladder"]["half"]["hash"]
        == new
    )
    assert play(copy / "cup.yaml", copy / "out")[0].played == 0


def test_a_removed_folder_is_reported_and_left_out(
    copy: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    gone = copy / "quarter_away"
    (copy / "subs" / "quarter").rename(gone)
    outcome, keys = play(copy / "cup.yaml", copy / "out")
    assert outcome.played == 0 and list(outcome.ladder.removed) == ["quarter"]
    warnings = [line for line in capsys.readouterr().err.splitlines() if "'quarter'" in line]
    assert len(warnings) == 1 and warnings[0].startswith(
        "marketsim: warning: ladder entrant 'quarter' was removed"
    )
    assert {r["entrant"] for r in read_rows(copy / "out")} == {"always", "half"}
    assert len(list((copy / "out" / MATCHES_DIR).glob("quarter__*.json"))) == 2  # kept
    recorded = yaml.safe_load((copy / "out" / TOURNAMENT_FILE).read_text())
    assert "quarter" not in recorded["ladder"] and "quarter" in recorded["removed"]
    # Back as it was: its records count again. Back changed: the rerun stops.
    gone.rename(copy / "subs" / "quarter")
    back, keys = play(copy / "cup.yaml", copy / "out")
    assert back.played == 0 and back.ladder.restored == ["quarter"]
    assert {r["entrant"] for r in read_rows(copy / "out")} == {"always", "half", "quarter"}
    gone = copy / "quarter_away"
    (copy / "subs" / "quarter").rename(gone)
    (gone / "agent.yaml").write_text(yaml.safe_dump(HALF))  # changed while away
    assert play(copy / "cup.yaml", copy / "out")[0].ladder.removed
    gone.rename(copy / "subs" / "quarter")
    with pytest.raises(TournamentError, match="'quarter' hash"):
        play(copy / "cup.yaml", copy / "out")


# Slow lane: 4-6 s, most of it the report's bootstrap and figures; its fast siblings check the
# results and the record of a removed entrant.
@pytest.mark.slow
def test_the_report_ranks_the_ladder_and_names_folders_hashes_and_removals(copy: Path) -> None:
    (copy / "subs" / "quarter").rename(copy / "quarter_away")
    assert play(copy / "cup.yaml", copy / "out", report=True)[0].report is not None
    report = (copy / "out" / "report.md").read_text(encoding="utf-8")
    ranking = report.split("## Ranking", 1)[1].split("##", 1)[0]
    assert "`always`" in ranking and "`half`" in ranking and "95% CI" in ranking
    assert "`quarter`" not in ranking
    entrants = report.split("## Entrants", 1)[1].split("##", 1)[0]
    digest = short(folder_hash(copy / "subs" / "half"))
    assert f"| `half` | `fixed_ratio` | `half/` | `{digest}` |" in entrants
    assert "| `always` | `always_accept` | the tournament file |" in entrants
    assert "Removed since their matches were recorded" in entrants and "`quarter`" in entrants


def test_the_other_keys_must_still_match(copy: Path) -> None:
    data = yaml.safe_load((copy / "cup.yaml").read_text())
    (copy / "cup.yaml").write_text(yaml.safe_dump({**data, "seeds": [0, 1]}))
    with pytest.raises(
        TournamentError, match=r"different tournament: seeds is \[0, 1\] in the file"
    ):
        play(copy / "cup.yaml", copy / "out")


def test_the_shipped_ladder_loads() -> None:
    ladder = load_tournament(ROOT / "tournaments" / "ladder.yaml")
    assert ladder.entrants_from == ROOT / "examples" / "agents"
    assert {"always", "fixed_low"} < set(ladder.entrants)
    kits = sorted(p.parent.name for p in (ROOT / "examples" / "agents").glob("*/agent.yaml"))
    entered = [n for n in ladder.entrants if ladder.entrants[n].folder is not None]
    assert sorted([*entered, *ladder.not_entered]) == kits
    # Every kit enters where the test environment has what it needs (make test installs the
    # plugin kit; node is on PATH in CI); the SB3 kit only once its train.py wrote model.zip.
    expected_out = set()
    if not (ROOT / "examples" / "agents" / "sb3" / "model.zip").exists():
        expected_out.add("sb3")
    if shutil.which("node") is None:
        expected_out.add("node_bot")
    assert set(ladder.not_entered) == expected_out, ladder.not_entered
