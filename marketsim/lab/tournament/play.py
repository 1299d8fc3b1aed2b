"""Run a tournament into an output folder, resumably, and rebuild its results and report.

The folder (``docs/tournaments.md``):

- ``tournament.yaml``: the resolved tournament, written first. A later run into the same
  folder must resolve to the same tournament (else ``TournamentError`` naming the first key
  that differs); it then plays only the matches not yet recorded. A ladder
  (``entrants_from``) may grow: its entrants are compared one by one with the file's
  ``ladder`` record (``ladder.ladder_changes``). A new folder's matches are played; a removed
  one is a warning, its records kept but out of ``results.csv`` (listed under ``removed``);
  a changed one (another folder hash) is a ``TournamentError`` unless ``replay_changed``
  drops its records (those where it plays and those against it as a background) to play
  them again. The file is then rewritten with the current entrants.
- ``matches/<entrant>__<seat>__<background>__<seed>.json``: one record per finished match,
  written atomically (temporary file, fsync, rename) the moment it comes back from a worker,
  so an interruption loses at most the matches in flight.
- ``failures/<key>.txt``: the traceback of a match that raised (it is retried next time).
- ``results.csv``: one row per evaluation day, every recorded match, sorted by the file's
  order (entrant, seat, background, seed, day); rebuilt from the records at the end.
- ``faults.csv`` and ``logs/<key>/<platform>.stderr.log``: only with out-of-process agents
  (``marketsim.lab.faults``): every recorded fault, rebuilt with ``results.csv``, and each
  such agent's stderr, written by the worker that plays the match.
- ``report.md``, ``report.html`` and the PNG figures (``marketsim.lab.tournament.report``).
- ``.marketsim.lock``: held while a process plays into the folder (``files.folder_lock``); a
  second process on the folder is refused at once, as on run and experiment folders.

Each match is one task of ``marketsim.lab.backends`` (a local process pool or Ray), handed back
the moment it finishes. Results do not depend on the backend, the number of workers or the
completion order: a match's record is a function of the match alone, and ``results.csv`` is
written sorted.
"""

from __future__ import annotations

import csv
import io
import sys
from collections.abc import Callable, Hashable
from contextlib import ExitStack
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

import yaml
from tqdm import tqdm

from marketsim.files import FolderInUse, csv_cells, folder_lock, write_text_atomic
from marketsim.lab.backends import BackendError, Call, check_backend, run_tasks
from marketsim.lab.configfile import differences
from marketsim.lab.faults import FAULTS_FILE, LOGS_DIR
from marketsim.lab.tournament.config import (
    Match,
    Tournament,
    TournamentError,
    load_tournament,
)
from marketsim.lab.tournament.ladder import LadderChanges, ladder_changes, short
from marketsim.lab.tournament.matches import (
    MATCHES_DIR,
    RESULT_COLUMNS,
    RESULTS_FILE,
    TOURNAMENT_FAULT_COLUMNS,
    TOURNAMENT_FILE,
    MatchRecord,
    play_match,
    read_records,
    record_path,
    sorted_faults,
    sorted_rows,
    write_record,
)

FAILURES_DIR = "failures"
# Keys of tournament.yaml compared entrant by entrant, not as a whole.
LADDER_KEYS = frozenset({"ladder", "removed", "not_entered"})
DEFAULT_OUT = Path("runs") / "tournaments"
# Imported once by the local fork server, so each worker forked from it starts in ~0.1 s
# instead of importing torch and the model itself (several seconds each, per pool).
PRELOAD = (
    "marketsim.lab.tournament.matches",
    "marketsim.lab.evaluation",
    "marketsim.lab.runner",
    "marketsim.env",
    "agents.ddpg",
    "agents.pi_ddpg",
)


@dataclass
class TournamentOutcome:
    """What ``run_tournament`` did.

    Attributes:
        out_dir: the output folder.
        matches: matches in the tournament.
        recorded_before: matches already recorded when the call started (skipped).
        played: matches played and recorded by this call.
        failed: matches that raised (their tracebacks are in ``failures/``).
        results: ``results.csv``.
        report: ``report.md``, or None if not written.
        ladder: how a ladder's entrants differ from the folder's record (empty otherwise).
    """

    out_dir: Path
    matches: int
    recorded_before: int
    played: int
    failed: list[Match] = field(default_factory=list)
    results: Path | None = None
    report: Path | None = None
    ladder: LadderChanges = field(default_factory=LadderChanges)


def default_out_dir(tournament: Tournament) -> Path:
    """``runs/tournaments/<name>``: the same each time, so rerunning the command resumes."""
    return DEFAULT_OUT / tournament.name


def run_tournament(
    tournament: Tournament | str | Path,
    out_dir: str | Path | None = None,
    *,
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    progress: bool = True,
    report: bool = True,
    on_record: Callable[[MatchRecord], None] | None = None,
    replay_changed: bool = False,
) -> TournamentOutcome:
    """Play every match of a tournament not yet recorded in ``out_dir``, then write
    ``results.csv`` and the report from all recorded matches.

    Args:
        tournament: a ``Tournament`` or the path of a tournament file.
        out_dir: the output folder (default ``runs/tournaments/<name>``).
        backend: ``"local"`` (process pool) or ``"ray"``.
        workers: matches at once (default: the cores available).
        address: Ray only: join the cluster at this address.
        progress: show a progress bar of matches.
        report: write ``report.md`` / ``report.html`` at the end.
        on_record: called after each match is recorded (a test's hook; an exception it
            raises stops the tournament with the record kept).
        replay_changed: a ladder entrant whose folder changed since its matches were
            recorded has them dropped and played again (else that is a ``TournamentError``).

    Raises:
        TournamentError: invalid tournament or backend, ``out_dir`` holds a different
            tournament (or a changed ladder entrant, without ``replay_changed``), or another
            process is playing into ``out_dir``.
        KeyboardInterrupt: Ctrl-C; the finished matches are recorded and ``results.csv``
            holds them.
    """
    if not isinstance(tournament, Tournament):
        tournament = load_tournament(tournament)
    try:
        check_backend(backend, address, workers)
    except BackendError as err:
        raise TournamentError("", str(err)) from None
    out = Path(out_dir) if out_dir is not None else default_out_dir(tournament)
    if out.exists() and not out.is_dir():
        raise TournamentError("", f"{out} exists and is not a folder")
    with ExitStack() as held:
        try:
            held.enter_context(folder_lock(out))  # one process per tournament folder
        except FolderInUse as err:
            raise TournamentError("", str(err)) from None
        changes = prepare_out_dir(out, tournament, replay_changed=replay_changed)
        _ladder_notes(out, tournament, changes)
        outcome = _run_locked(
            tournament, out, backend, workers, address, progress, report, on_record
        )
        outcome.ladder = changes
        return outcome


def _run_locked(
    tournament: Tournament,
    out: Path,
    backend: str,
    workers: int | None,
    address: str | None,
    progress: bool,
    report: bool,
    on_record: Callable[[MatchRecord], None] | None,
) -> TournamentOutcome:
    records = read_records(out, tournament)
    before = len(records)
    pending = [m for m in tournament.matches() if m not in records]
    outcome = TournamentOutcome(out, len(tournament.matches()), before, 0)

    bar = tqdm(
        total=outcome.matches,
        initial=before,
        desc=tournament.name,
        unit="match",
        disable=not progress,
        dynamic_ncols=True,
    )

    def recorded(_: Hashable, record: MatchRecord) -> None:
        write_record(out, record)
        _clear_failure(out, record.match)
        records[record.match] = record
        outcome.played += 1
        bar.set_postfix_str(f"{record.match.key} {record.seconds:.1f}s", refresh=False)
        bar.update()
        if on_record is not None:
            on_record(record)

    def failed(match: Match, details: str) -> None:
        folder = out / FAILURES_DIR
        folder.mkdir(parents=True, exist_ok=True)
        (folder / f"{match.key}.txt").write_text(details, encoding="utf-8")
        outcome.failed.append(match)
        tqdm.write(
            f"marketsim: match {match.key} failed (see {folder / match.key}.txt)", file=sys.stderr
        )

    logs = out.absolute() / LOGS_DIR  # a worker's working folder may be another
    try:
        run_tasks(
            [Call(m, play_match, (tournament, m, logs / m.key)) for m in pending],
            recorded,
            on_failure=failed,
            backend=backend,
            workers=workers,
            threads=tournament.threads,
            address=address,
            preload=PRELOAD,
        )
    except BaseException:
        bar.close()
        write_results(out, tournament, records)  # what finished, for a look before resuming
        raise
    bar.close()
    outcome.results = write_results(out, tournament, records)
    if report:
        from marketsim.lab.tournament.report import write_report  # matplotlib: only to report

        outcome.report = write_report(out)
    return outcome


def prepare_out_dir(
    out: Path, tournament: Tournament, *, replay_changed: bool = False
) -> LadderChanges:
    """Create ``out`` with ``tournament.yaml``, or check that it holds this tournament (a
    ladder's entrants may differ: see the module's docstring).

    Returns:
        How the ladder's entrants differ from the folder's record (empty for a new folder).

    Raises:
        TournamentError: ``out`` is a file, holds another tournament (the message names the
            first key that differs), holds match records without a tournament file, or a
            ladder entrant changed and ``replay_changed`` is false.
    """
    if out.exists() and not out.is_dir():
        raise TournamentError("", f"{out} exists and is not a folder")
    recorded_file = out / TOURNAMENT_FILE
    mine = tournament.to_dict()
    if recorded_file.is_file():
        try:
            recorded = yaml.safe_load(recorded_file.read_text(encoding="utf-8"))
        except (OSError, yaml.YAMLError) as err:
            raise TournamentError("", f"cannot read {recorded_file}: {err}") from None
        if not isinstance(recorded, dict):
            raise TournamentError("", f"{recorded_file} is not a tournament file")
        changes = ladder_changes(recorded, mine.get("ladder", {}))
        # A background named after a changed ladder entrant changed with it: replayed below.
        named = tournament.background_entrants
        ignored = LADDER_KEYS | {
            f"backgrounds.{b}" for b, e in named.items() if e in changes.changed
        }
        found = differences(recorded, mine, ignored)
        if found:
            where, theirs, given = found[0]
            others = [path for path, _, _ in found[1:]]
            more = f" (also {', '.join(others[:3])}{', ...' if len(others) > 3 else ''})"
            raise TournamentError(
                "",
                f"{out} holds a different tournament: {where} is {given!r} in the file given, "
                f"{theirs!r} in {recorded_file}{more if others else ''}; use another --out "
                "folder, or the recorded file to resume",
            )
        if changes.changed and not replay_changed:
            raise TournamentError("", _changed_message(out, tournament, changes))
        for match in _replayed(tournament, changes):
            record_path(out, match).unlink(missing_ok=True)
        if changes:
            _write_tournament_file(recorded_file, tournament, changes.removed)
        return changes
    if (out / MATCHES_DIR).is_dir() or (out / RESULTS_FILE).exists():
        raise TournamentError(
            "", f"{out} holds tournament results but no {TOURNAMENT_FILE}; use another --out folder"
        )
    out.mkdir(parents=True, exist_ok=True)
    _write_tournament_file(recorded_file, tournament, {})
    return LadderChanges()


def _write_tournament_file(path: Path, tournament: Tournament, removed: dict) -> None:
    """``tournament.yaml``: the resolved tournament, and the ladder entrants removed since
    their matches were recorded (``removed``: name -> their last ``ladder`` entry)."""
    header = (
        f"# Resolved tournament of this folder ({datetime.now():%Y-%m-%d %H:%M:%S}).\n"
        "# `marketsim tournament FILE --out THIS_DIR` with the same FILE resumes it.\n"
    )
    data = tournament.to_dict()
    if removed:
        data["removed"] = removed
    text = yaml.safe_dump(data, sort_keys=False, default_flow_style=False)
    write_text_atomic(path, header + text)


def _replayed(tournament: Tournament, changes: LadderChanges) -> list[Match]:
    """The matches a changed ladder entrant played: as the entrant, or as a background named
    after it."""
    named = tournament.background_entrants
    return [
        m
        for m in tournament.matches()
        if m.entrant in changes.changed or named.get(m.background) in changes.changed
    ]


def _changed_message(out: Path, tournament: Tournament, changes: LadderChanges) -> str:
    hashes = "; ".join(
        f"{name!r} hash {short(old) or '(none)'} recorded, {short(new)} now"
        for name, (old, new) in changes.changed.items()
    )
    recorded = sum(record_path(out, m).is_file() for m in _replayed(tournament, changes))
    return (
        f"{out}: ladder entrant(s) changed since their matches were recorded: {hashes}; enter "
        "a changed folder under a new name to keep both, or rerun with --replay-changed to "
        f"drop its recorded matches ({recorded} in all) and play them again"
    )


def _ladder_notes(out: Path, tournament: Tournament, changes: LadderChanges) -> None:
    """One line on stderr per ignored folder set, removed entrant and replayed entrant."""
    lines = []
    if tournament.ignored_folders:
        names = ", ".join(p.name for p in tournament.ignored_folders)
        lines.append(f"warning: entrants_from: ignored folder(s) without an agent.yaml: {names}")
    for reason in tournament.not_entered.values():
        lines.append(f"warning: not entered: {reason}")
    for name, entry in changes.removed.items():
        lines.append(
            f"warning: ladder entrant {name!r} was removed ({entry.get('folder')} is gone or "
            f"has no agent.yaml): its records stay in {out / MATCHES_DIR} but are left out of "
            "results.csv and the ranking"
        )
    for name, (old, new) in changes.changed.items():
        lines.append(
            f"note: ladder entrant {name!r} changed (hash {short(old)} -> {short(new)}): its "
            "recorded matches were dropped and are played again"
        )
    for line in lines:
        print(f"marketsim: {line}", file=sys.stderr)


def write_results(out: Path, tournament: Tournament, records: dict[Match, MatchRecord]) -> Path:
    """``results.csv`` from the records, sorted (entrant, seat, background, seed, day in the
    file's order), floats to 12 significant digits; written atomically. With it
    ``faults.csv``, the records' faults in the same order, if there are any (else none)."""
    path = out / RESULTS_FILE
    _write_table(path, RESULT_COLUMNS, sorted_rows(tournament, records))
    faults = sorted_faults(tournament, records)
    if faults:
        _write_table(out / FAULTS_FILE, TOURNAMENT_FAULT_COLUMNS, faults)
    else:  # none left: a replayed match's faults are gone with its old record
        (out / FAULTS_FILE).unlink(missing_ok=True)
    return path


def _write_table(path: Path, columns: tuple[str, ...], rows: list[dict]) -> None:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns, lineterminator="\n", extrasaction="ignore")
    writer.writeheader()
    writer.writerows(csv_cells(r) for r in rows)
    write_text_atomic(path, buffer.getvalue())


def _clear_failure(out: Path, match: Match) -> None:
    (out / FAILURES_DIR / f"{match.key}.txt").unlink(missing_ok=True)
