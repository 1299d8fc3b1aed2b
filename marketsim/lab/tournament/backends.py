"""Where matches run: a local process pool, or Ray tasks (one machine or a cluster).

Both backends take the matches still to play, run each as one task of
``matches.play_match`` and hand every record back to the caller as soon as it finishes
(``on_record``), in completion order; the caller writes it to disk at once. Results do not
depend on the backend, the number of workers or the completion order: a match's record is a
function of the match alone, and ``results.csv`` is written sorted.

Threads: each task runs with ``Tournament.threads`` torch threads (default 1), set in the
worker before any match (``init_worker``), with ``OMP_NUM_THREADS`` and ``MKL_NUM_THREADS`` to
the same value. The count is a property of the tournament, not of the worker count, because a
learner's floating-point results change with it (measured: the critic loss differs in the
last digits between 1 and 2 threads, and diverges over a training run); parallelism comes from
running matches side by side, so ``workers x threads`` should not exceed the cores.

- ``local``: ``concurrent.futures.ProcessPoolExecutor`` with ``workers`` processes, forked
  from a ``forkserver`` that has imported the model and torch but run nothing (``spawn`` on
  Windows). Not a plain ``fork`` of this process: a fork of a parent that already ran torch's
  OpenMP pool (validation builds every agent) can deadlock.
- ``ray``: ``ray.init(num_cpus=workers * threads)`` on this machine, or
  ``ray.init(address=...)`` to join a running cluster; one ``@ray.remote(num_cpus=threads)``
  task per match. Needs ``pip install marketsim[ray]`` (plain ``ray``, no RLlib).
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import traceback
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any

from marketsim.lab.tournament.config import Match, Tournament, TournamentError
from marketsim.lab.tournament.matches import MatchRecord, play_match

BACKENDS = ("local", "ray")
THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS")
# Imported once by the fork server, so each worker forked from it starts in ~0.1 s instead
# of importing torch and the model itself (several seconds each, per pool).
PRELOAD = (
    "marketsim.lab.tournament.matches",
    "marketsim.lab.evaluation",
    "marketsim.lab.runner",
    "marketsim.env",
    "agents.ddpg",
    "agents.pi_ddpg",
)


class MatchFailed(RuntimeError):
    """A match raised; ``match`` is the match and ``details`` the worker's traceback text."""

    def __init__(self, match: Match, details: str) -> None:
        super().__init__(f"match {match.key} failed: {details.strip().splitlines()[-1]}")
        self.match = match
        self.details = details


def available_cores() -> int:
    """The CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


def init_worker(threads: int) -> None:
    """Set a worker's thread counts before it plays a match (pool initializer, Ray task)."""
    for name in THREAD_VARIABLES:
        os.environ[name] = str(threads)
    import torch  # after the thread variables are set, so torch reads them

    if torch.get_num_threads() != threads:
        torch.set_num_threads(threads)


def _init_pool_worker(threads: int) -> None:
    """Initializer of a local pool's workers: Ctrl-C goes to the parent, which stops them
    (else every worker prints its own KeyboardInterrupt traceback)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    init_worker(threads)


def run_matches(
    tournament: Tournament,
    pending: Sequence[Match],
    on_record: Callable[[MatchRecord], None],
    *,
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    on_failure: Callable[[Match, str], None] | None = None,
) -> None:
    """Play ``pending`` matches and pass each record to ``on_record`` as it finishes.

    Args:
        tournament: the tournament.
        pending: matches to play.
        on_record: called in this process with each finished record (write it to disk here).
            An exception it raises stops the tournament: matches in flight are abandoned.
        backend: ``"local"`` or ``"ray"``.
        workers: matches played at once (default: the cores available, at most the matches).
        address: Ray only: the address of a running cluster (``ray.init(address=...)``).
        on_failure: called with a match that raised and the traceback text; the others go
            on. Default: raise ``MatchFailed`` at once.

    Raises:
        TournamentError: an unknown backend, ``address`` without Ray, or Ray not installed.
        MatchFailed: a match raised and ``on_failure`` is None.
    """
    if backend not in BACKENDS:
        raise TournamentError("", f"unknown backend {backend!r}; choose {' or '.join(BACKENDS)}")
    if address is not None and backend != "ray":
        raise TournamentError("", "--address joins a Ray cluster: it needs --backend ray")
    if workers is not None and (isinstance(workers, bool) or workers < 1):
        raise TournamentError("", f"workers must be an integer >= 1, got {workers!r}")
    if not pending:
        return
    if workers is None:
        workers = available_cores()
    workers = min(workers, len(pending))

    def failed(match: Match, details: str) -> None:
        if on_failure is None:
            raise MatchFailed(match, details)
        on_failure(match, details)

    if backend == "ray":
        _run_ray(tournament, pending, on_record, failed, workers, address)
    else:
        _run_local(tournament, pending, on_record, failed, workers)


def _play(tournament: Tournament, match: Match) -> tuple[MatchRecord | None, str]:
    """A task: (record, "") or (None, traceback text), so one failure does not end the rest."""
    try:
        return play_match(tournament, match), ""
    except Exception:  # noqa: BLE001 (reported to the caller with the match)
        return None, traceback.format_exc()


# --------------------------------------------------------------------------- local


def _run_local(
    tournament: Tournament,
    pending: Sequence[Match],
    on_record: Callable[[MatchRecord], None],
    failed: Callable[[Match, str], None],
    workers: int,
) -> None:
    if "forkserver" in multiprocessing.get_all_start_methods():
        context = multiprocessing.get_context("forkserver")
        context.set_forkserver_preload(list(PRELOAD))
    else:  # Windows
        context = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(
        max_workers=workers,
        mp_context=context,
        initializer=_init_pool_worker,
        initargs=(tournament.threads,),
    )
    try:
        # All at once: the pool hands them out as workers free up, in the file's order.
        futures = {pool.submit(_play, tournament, m): m for m in pending}
        waiting = set(futures)
        while waiting:
            done, waiting = wait(waiting, return_when=FIRST_COMPLETED)
            for future in sorted(done, key=lambda f: tournament.order(futures[f])):
                record, details = future.result()
                if record is None:
                    failed(futures[future], details)
                else:
                    on_record(record)
    except BaseException:
        # Ctrl-C, or on_record / failed raised: drop what has not started and stop the workers
        # now; the matches in flight are lost (and replayed by the next run). The processes
        # are taken before shutdown(), which forgets them.
        processes = list((getattr(pool, "_processes", None) or {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        _terminate(processes)
        raise
    pool.shutdown(wait=True)


def _terminate(processes: Sequence[Any]) -> None:
    """Stop worker processes at once: SIGTERM, up to 2 s to go, then SIGKILL for any that did
    not (the interpreter's exit would otherwise wait for them to finish their match)."""
    for process in processes:
        if process.is_alive():
            process.terminate()
    for process in processes:
        process.join(timeout=2)
        if process.is_alive():
            process.kill()
            process.join(timeout=5)


# --------------------------------------------------------------------------- ray


def import_ray() -> Any:
    """The ``ray`` module, or a one-line ``TournamentError`` saying how to install it."""
    try:
        import ray  # optional: only the ray backend needs it
    except ImportError:
        raise TournamentError(
            "", "--backend ray needs Ray: pip install 'marketsim[ray]' (or pip install ray)"
        ) from None
    return ray


def _ray_play(tournament: Tournament, match: Match) -> tuple[MatchRecord | None, str]:
    init_worker(tournament.threads)
    return _play(tournament, match)


def _run_ray(
    tournament: Tournament,
    pending: Sequence[Match],
    on_record: Callable[[MatchRecord], None],
    failed: Callable[[Match, str], None],
    workers: int,
    address: str | None,
) -> None:
    ray = import_ray()
    threads = tournament.threads
    started = False
    if not ray.is_initialized():
        options: dict[str, Any] = {
            "include_dashboard": False,
            "log_to_driver": False,
            "configure_logging": False,
        }
        if address is not None:
            ray.init(address=address, **options)
        else:
            # Logical CPUs: `workers` tasks of `threads` CPUs each run at once. Ray starts its
            # workers at niceness 15 by default; on a machine shared with other work that
            # starves them (measured: 40 s instead of 4 s to import torch), and the local pool
            # runs at the caller's priority, so this instance keeps it too.
            ray.init(num_cpus=workers * threads, _system_config={"worker_niceness": 0}, **options)
        started = True
    refs: dict[Any, Match] = {}
    try:
        task = ray.remote(num_cpus=threads, max_retries=0)(_ray_play)
        shared = ray.put(tournament)
        refs = {task.remote(shared, m): m for m in pending}
        waiting = list(refs)
        while waiting:
            done, waiting = ray.wait(waiting, num_returns=1)
            for ref in done:
                record, details = ray.get(ref)
                if record is None:
                    failed(refs[ref], details)
                else:
                    on_record(record)
    except BaseException:
        for ref in refs:  # finished ones are left alone
            ray.cancel(ref, force=True)
        raise
    finally:
        if started:
            ray.shutdown()
