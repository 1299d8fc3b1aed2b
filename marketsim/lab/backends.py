"""Where work runs side by side: local worker processes, or Ray tasks (one machine or a cluster).

Tournaments (one task per match), experiments (one per variant's run over seeds) and
``tools/seed_table.py`` (one per seed) hand ``run_tasks`` a list of tasks; it runs at most
``workers`` at once and passes each result back to the caller, in this process, the moment it
finishes (completion order; tasks finishing together in the list's order). A task that raises
is reported with its traceback text (``on_failure``) and the others go on.

Two kinds of task, one kind per call:

- ``Call(key, function, args)``: ``function(*args)`` in a worker process, its return value the
  result. The function and its arguments must pickle (a module-level function). On a stop the
  calls in flight are abandoned: their workers are terminated at once, and rerunning the caller
  redoes them (a tournament replays the matches it has not recorded).
- ``Command(key, argv, log)``: a subprocess (a ``marketsim`` verb) with its output appended to
  ``log`` after a ``$ argv`` line; the result is a ``CommandResult`` (exit code, seconds). A
  command sets its own threads (``--threads``). On a stop each running command gets SIGINT and
  is waited for, so a ``marketsim run`` finishes its day, checkpoints and exits 130; a second
  Ctrl-C meanwhile sends a second SIGINT, which stops it at once (at its last checkpoint).

A stop is a ``KeyboardInterrupt`` in the caller's main thread while ``run_tasks`` waits (Ctrl-C,
or SIGTERM under ``cliargs.SigtermAsInterrupt``, as every verb runs it), or a callback that
raises; ``run_tasks`` then starts nothing more, stops what runs as above and re-raises.

Threads: each call runs with ``threads`` torch threads, set in its worker before the call
(``init_worker``, with ``OMP_NUM_THREADS`` and ``MKL_NUM_THREADS`` to the same value). The
count is the caller's (a tournament's ``threads``), never derived from the worker count,
because a learner's floating-point results change with it; parallelism comes from tasks side
by side, so ``workers x threads`` should not exceed the cores. On Ray each task asks for
``threads`` CPUs.

- ``local``: calls go to a ``concurrent.futures.ProcessPoolExecutor`` of ``workers`` processes,
  forked from a ``forkserver`` that has imported ``preload`` (the model, torch) but run
  nothing (``spawn`` on Windows). Not a plain ``fork`` of this process: a fork of a parent that
  already ran torch's OpenMP pool can deadlock. Commands are subprocesses of this process, each
  in a session of its own, so a Ctrl-C at the terminal reaches only this process, which
  forwards it once.
- ``ray``: ``ray.init(num_cpus=workers * threads)`` on this machine, or
  ``ray.init(address=...)`` to join a running cluster; one ``@ray.remote(num_cpus=threads)``
  task per task. A command runs on whichever node takes it, in this process's working folder,
  so the nodes must share the file system at the same paths (one machine always does). Needs
  ``pip install marketsim[ray]`` (plain ``ray``, no RLlib).
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import subprocess
import time
import traceback
from collections.abc import Callable, Hashable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from marketsim.lab.signals import sigint_deliverable

BACKENDS = ("local", "ray")
THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS")
POLL_SECONDS = 0.2  # how often running commands are looked at


class BackendError(ValueError):
    """A backend that cannot run: unknown, bad workers, ``address`` without Ray, Ray not
    installed. One line; each verb reports it as its own error (exit code 2)."""


class TaskFailed(RuntimeError):
    """A task raised and the caller gave no ``on_failure``: ``key`` is the task's key and
    ``details`` the worker's traceback text."""

    def __init__(self, key: Hashable, details: str) -> None:
        super().__init__(f"task {key} failed: {details.strip().splitlines()[-1]}")
        self.key = key
        self.details = details


@dataclass(frozen=True)
class Call:
    """``function(*args)`` in a worker process; ``key`` names it to the callbacks."""

    key: Hashable
    function: Callable[..., Any]
    args: tuple[Any, ...] = ()


@dataclass(frozen=True)
class Command:
    """``argv`` as a subprocess, its output appended to ``log``; run in ``cwd`` (default: this
    process's working folder)."""

    key: Hashable
    argv: tuple[str, ...]
    log: Path
    cwd: Path | None = None


@dataclass(frozen=True)
class CommandResult:
    """What a command ended with: its exit code (130: stopped by SIGINT) and its wall time."""

    returncode: int
    seconds: float


Task = Call | Command


def available_cores() -> int:
    """The CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


def init_worker(threads: int) -> None:
    """Set a worker's thread counts before it runs a call (pool initializer, Ray task)."""
    for name in THREAD_VARIABLES:
        os.environ[name] = str(threads)
    import torch  # after the thread variables are set, so torch reads them

    if torch.get_num_threads() != threads:
        torch.set_num_threads(threads)


def import_ray() -> Any:
    """The ``ray`` module, or a one-line ``BackendError`` saying how to install it."""
    try:
        import ray  # optional: only the ray backend needs it
    except ImportError:
        raise BackendError(
            "--backend ray needs Ray: pip install 'marketsim[ray]' (or pip install ray)"
        ) from None
    return ray


def check_backend(backend: str, address: str | None = None, workers: int | None = None) -> None:
    """Refuse, before anything runs, a backend ``run_tasks`` could not use.

    Raises:
        BackendError: an unknown backend, ``workers`` not an integer >= 1, ``address``
            without Ray, or Ray asked for but not installed.
    """
    if backend not in BACKENDS:
        raise BackendError(f"unknown backend {backend!r}; choose {' or '.join(BACKENDS)}")
    if address is not None and backend != "ray":
        raise BackendError("--address joins a Ray cluster: it needs --backend ray")
    if workers is not None and (
        isinstance(workers, bool) or not isinstance(workers, int) or workers < 1
    ):
        raise BackendError(f"workers must be an integer >= 1, got {workers!r}")
    if backend == "ray":
        import_ray()


def run_tasks(
    tasks: Sequence[Task],
    on_result: Callable[[Hashable, Any], None],
    *,
    on_failure: Callable[[Hashable, str], None] | None = None,
    backend: str = "local",
    workers: int | None = None,
    threads: int = 1,
    address: str | None = None,
    preload: Sequence[str] = (),
) -> None:
    """Run ``tasks``, at most ``workers`` at once, and pass each result to ``on_result(key,
    result)`` as it finishes.

    Args:
        tasks: all ``Call`` or all ``Command``, with distinct keys.
        on_result: called in this process with a task's key and its result (a call's return
            value; a command's ``CommandResult``, whatever its exit code). Write it to disk
            here. An exception it raises stops the other tasks (module docstring) and is
            re-raised.
        on_failure: called with the key of a task that raised (or whose worker or Ray task
            died) and the traceback text; the others go on. Default: raise ``TaskFailed``.
        backend: ``"local"`` or ``"ray"``.
        workers: tasks at once (default: the cores available over ``threads``; at most the
            tasks).
        threads: torch threads of each call; the CPUs each task asks of Ray.
        address: Ray only: the address of a running cluster.
        preload: modules the local fork server imports once for every worker (calls only).

    Raises:
        BackendError: as ``check_backend``, or ``threads`` not an integer >= 1.
        TypeError: a list mixing calls and commands.
        ValueError: two tasks with one key.
        TaskFailed: a task raised and ``on_failure`` is None.
        KeyboardInterrupt: a stop, once the tasks in flight are stopped.
    """
    check_backend(backend, address, workers)
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise BackendError(f"threads must be an integer >= 1, got {threads!r}")
    kinds = {type(task) for task in tasks}
    if not kinds <= {Call, Command} or len(kinds) > 1:
        raise TypeError("tasks must be all Call or all Command")
    if len({task.key for task in tasks}) != len(tasks):
        raise ValueError("tasks must have distinct keys")
    if not tasks:
        return
    if workers is None:
        workers = max(1, available_cores() // threads)
    workers = min(workers, len(tasks))

    def failed(key: Hashable, details: str) -> None:
        if on_failure is None:
            raise TaskFailed(key, details)
        on_failure(key, details)

    if backend == "ray":
        _run_ray(tasks, on_result, failed, workers, threads, address)
    elif kinds == {Call}:
        _run_calls(tasks, on_result, failed, workers, threads, preload)
    else:
        _run_commands(tasks, on_result, failed, workers)


def _call(function: Callable[..., Any], args: tuple[Any, ...]) -> tuple[bool, Any]:
    """A call in a worker: (True, its value) or (False, traceback text), so one failure does
    not end the rest."""
    try:
        return True, function(*args)
    except Exception:  # noqa: BLE001 (reported to the caller with the task's key)
        return False, traceback.format_exc()


# --------------------------------------------------------------------------- local calls


def _init_pool_worker(threads: int) -> None:
    """Initializer of a local pool's workers: Ctrl-C goes to the parent, which stops them
    (else every worker prints its own KeyboardInterrupt traceback)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    init_worker(threads)


def _run_calls(
    tasks: Sequence[Call],
    on_result: Callable[[Hashable, Any], None],
    failed: Callable[[Hashable, str], None],
    workers: int,
    threads: int,
    preload: Sequence[str],
) -> None:
    if "forkserver" in multiprocessing.get_all_start_methods():
        context = multiprocessing.get_context("forkserver")
        context.set_forkserver_preload(list(preload))
    else:  # Windows
        context = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(
        max_workers=workers,
        mp_context=context,
        initializer=_init_pool_worker,
        initargs=(threads,),
    )
    try:
        # All at once: the pool hands them out as workers free up, in the list's order.
        futures = {pool.submit(_call, t.function, t.args): i for i, t in enumerate(tasks)}
        waiting = set(futures)
        while waiting:
            done, waiting = wait(waiting, return_when=FIRST_COMPLETED)
            for future in sorted(done, key=futures.__getitem__):
                key = tasks[futures[future]].key
                ok, value = future.result()
                if ok:
                    on_result(key, value)
                else:
                    failed(key, value)
    except BaseException:
        # A stop: drop what has not started and end the workers now; the calls in flight are
        # lost. The processes are taken before shutdown(), which forgets them.
        processes = list((getattr(pool, "_processes", None) or {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        _terminate(processes)
        raise
    pool.shutdown(wait=True)


def _terminate(processes: Sequence[Any]) -> None:
    """Stop worker processes at once: SIGTERM, up to 2 s to go, then SIGKILL for any that did
    not (the interpreter's exit would otherwise wait for them to finish their call)."""
    for process in processes:
        if process.is_alive():
            process.terminate()
    for process in processes:
        process.join(timeout=2)
        if process.is_alive():
            process.kill()
            process.join(timeout=5)


# --------------------------------------------------------------------------- commands


def _start(command: Command, cwd: Path | None = None) -> subprocess.Popen:
    """Start a command, its output appended to its log after a ``$ argv`` line."""
    command.log.parent.mkdir(parents=True, exist_ok=True)
    with open(command.log, "a", encoding="utf-8") as log:
        log.write(f"$ {' '.join(command.argv)}\n")
        log.flush()
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        # Own session: a Ctrl-C reaches the parent, which forwards it once. SIGINT neither
        # blocked (Ray) nor ignored (nohup, &) for the child: both pass exec and lose stops.
        unblock = hasattr(signal, "pthread_sigmask")  # not on Windows
        mask = signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT}) if unblock else None
        try:
            with sigint_deliverable():
                return subprocess.Popen(
                    list(command.argv),
                    stdout=log,
                    stderr=subprocess.STDOUT,
                    env=env,
                    cwd=command.cwd or cwd,
                    start_new_session=True,
                )
        finally:
            if unblock:
                signal.pthread_sigmask(signal.SIG_SETMASK, mask)


def _stop(processes: Sequence[subprocess.Popen]) -> None:
    """SIGINT to each running command and wait for it (a run checkpoints); a second
    KeyboardInterrupt meanwhile sends another, which stops a run at once."""
    interrupts = 0
    while True:
        running = [p for p in processes if p.poll() is None]
        if not running:
            return
        try:
            if interrupts < 2:
                for process in running:
                    process.send_signal(signal.SIGINT)
                interrupts += 1
            for process in running:
                process.wait()
        except KeyboardInterrupt:
            continue


def _run_commands(
    tasks: Sequence[Command],
    on_result: Callable[[Hashable, Any], None],
    failed: Callable[[Hashable, str], None],
    workers: int,
) -> None:
    pending = list(enumerate(tasks))
    running: dict[int, tuple[Command, subprocess.Popen, float]] = {}  # by index in the list
    try:
        while pending or running:
            while pending and len(running) < workers:
                i, task = pending.pop(0)
                try:
                    running[i] = (task, _start(task), time.perf_counter())
                except Exception:  # noqa: BLE001 (could not start: reported, the rest go on)
                    failed(task.key, traceback.format_exc())
            time.sleep(POLL_SECONDS)
            for i in sorted(running):
                task, process, start = running[i]
                if process.poll() is not None:
                    del running[i]
                    seconds = time.perf_counter() - start
                    on_result(task.key, CommandResult(process.returncode, seconds))
    except BaseException:
        _stop([process for _, process, _ in running.values()])
        raise


def _command_task(command: Command, cwd: Path) -> CommandResult:
    """A command run to its end inside a Ray task; a cancellation (KeyboardInterrupt in this
    task) stops it as a local stop does."""
    start = time.perf_counter()
    process = _start(command, cwd)
    try:
        while process.poll() is None:  # polled: a blocking wait would not see the cancellation
            time.sleep(POLL_SECONDS)
    except KeyboardInterrupt:
        process.send_signal(signal.SIGINT)
        try:
            while process.poll() is None:
                time.sleep(POLL_SECONDS)
        except KeyboardInterrupt:  # cancelled again: stop at once
            process.send_signal(signal.SIGINT)
            process.wait()
    return CommandResult(process.returncode, time.perf_counter() - start)


# --------------------------------------------------------------------------- ray


def _ray_call(threads: int, function: Callable[..., Any], *args: Any) -> tuple[bool, Any]:
    init_worker(threads)
    return _call(function, args)


def _ray_command(command: Command, cwd: Path) -> tuple[bool, Any]:
    try:
        return True, _command_task(command, cwd)
    except Exception:  # noqa: BLE001 (reported to the caller with the task's key)
        return False, traceback.format_exc()


def _run_ray(
    tasks: Sequence[Task],
    on_result: Callable[[Hashable, Any], None],
    failed: Callable[[Hashable, str], None],
    workers: int,
    threads: int,
    address: str | None,
) -> None:
    ray = import_ray()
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
            # Ray's processes inherit an ignored SIGINT (a shell's background job), which
            # would keep a cancelled command task from ever seeing its KeyboardInterrupt.
            with sigint_deliverable():
                ray.init(
                    num_cpus=workers * threads, _system_config={"worker_niceness": 0}, **options
                )
        started = True
    commands = isinstance(tasks[0], Command)
    refs: dict[Any, int] = {}
    try:
        remote = ray.remote(num_cpus=threads, max_retries=0)
        if commands:
            task_fn = remote(_ray_command)
            cwd = Path.cwd()
            refs = {task_fn.remote(t, cwd): i for i, t in enumerate(tasks)}
        else:
            task_fn = remote(_ray_call)
            # An argument shared by several calls (a tournament) is sent to the store once.
            shared: dict[int, Any] = {}
            seen: dict[int, int] = {}
            for t in tasks:
                for arg in t.args:
                    seen[id(arg)] = seen.get(id(arg), 0) + 1
            for t in tasks:
                for arg in t.args:
                    if seen[id(arg)] > 1 and id(arg) not in shared:
                        shared[id(arg)] = ray.put(arg)
            refs = {
                task_fn.remote(threads, t.function, *(shared.get(id(a), a) for a in t.args)): i
                for i, t in enumerate(tasks)
            }
        waiting = list(refs)
        while waiting:
            done, waiting = ray.wait(waiting, num_returns=1)
            for ref in sorted(done, key=refs.__getitem__):
                key = tasks[refs[ref]].key
                try:
                    ok, value = ray.get(ref)
                except Exception:  # noqa: BLE001 (a worker or task that died: that task failed)
                    ok, value = False, traceback.format_exc()
                if ok:
                    on_result(key, value)
                else:
                    failed(key, value)
    except BaseException:
        if commands:
            _stop_ray_commands(ray, list(refs))
        else:
            for ref in refs:  # finished ones are left alone
                ray.cancel(ref, force=True)
        raise
    finally:
        if started:
            ray.shutdown()


def _stop_ray_commands(ray: Any, refs: list[Any]) -> None:
    """Cancel the command tasks (each forwards SIGINT to its command) and wait for them; a
    second KeyboardInterrupt cancels them again. Ray may resolve a cancelled task before its
    command has ended (it still checkpoints, in its own session, and can outlive this call)."""
    cancels = 0
    while True:
        try:
            if cancels < 2:
                for ref in refs:
                    ray.cancel(ref, force=False)
                cancels += 1
            ray.wait(refs, num_returns=len(refs))
            return
        except KeyboardInterrupt:
            continue
