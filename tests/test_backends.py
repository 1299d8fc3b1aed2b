"""``marketsim.lab.backends``: results in completion order, failures isolated with their
traceback, each call's threads, and a stop that ends calls at once and lets commands stop at
their checkpoint, on the local backend and (slow) on Ray."""

from __future__ import annotations

import importlib.util
import os
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from marketsim.lab.backends import (
    BackendError,
    Call,
    Command,
    CommandResult,
    TaskFailed,
    check_backend,
    run_tasks,
)

HAS_RAY = importlib.util.find_spec("ray") is not None


def after(seconds: float, value: Any) -> Any:
    time.sleep(seconds)
    return value


def boom(value: Any) -> Any:
    raise ValueError(f"boom {value}")


def threads() -> tuple[int, str]:
    import torch  # the worker's torch, as set before the call

    return torch.get_num_threads(), os.environ["OMP_NUM_THREADS"]


def pid_then_sleep(path: str) -> None:
    Path(path).write_text(str(os.getpid()))
    time.sleep(120)


# A command that, on SIGINT, takes a moment (a run's checkpoint), leaves a mark and exits 130.
STOPPABLE = """
import signal, sys, time
def stop(*_):
    time.sleep(0.5)
    open(sys.argv[1], "w").write("stopped")
    sys.exit(130)
signal.signal(signal.SIGINT, stop)
print("running", flush=True)
time.sleep(120)
"""


def collect() -> tuple[list[tuple[Any, Any]], Any]:
    seen: list[tuple[Any, Any]] = []
    return seen, lambda key, value: seen.append((key, value))


def test_calls_come_back_as_they_finish_and_a_failure_leaves_the_others() -> None:
    seen, on_result = collect()
    failures: list[tuple[Any, str]] = []
    tasks = [
        Call("slow", after, (5.0, "slow")),
        Call("fails", boom, (7,)),
        Call("fast", after, (0.0, "fast")),
        Call("threads", threads),
    ]
    run_tasks(
        tasks,
        on_result,
        on_failure=lambda key, details: failures.append((key, details)),
        workers=2,
        threads=1,
    )
    assert [key for key, _ in seen][-1] == "slow"  # completion order, not the list's
    assert dict(seen) == {"slow": "slow", "fast": "fast", "threads": (1, "1")}
    ((key, details),) = failures
    assert key == "fails"
    assert "Traceback" in details and "ValueError: boom 7" in details


def test_a_failure_without_on_failure_raises_with_the_traceback() -> None:
    with pytest.raises(TaskFailed, match="task fails failed: ValueError: boom 1") as caught:
        run_tasks([Call("fails", boom, (1,))], lambda *_: None, workers=1)
    assert "Traceback" in caught.value.details


def test_a_stop_ends_the_calls_in_flight_at_once(tmp_path: Path) -> None:
    pid_file = tmp_path / "pid"

    def stop(key: Any, value: Any) -> None:
        deadline = time.monotonic() + 60
        while not pid_file.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        raise KeyboardInterrupt

    tasks = [Call("long", pid_then_sleep, (str(pid_file),)), Call("quick", after, (1.0, 1))]
    start = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        run_tasks(tasks, stop, workers=2)
    assert time.monotonic() - start < 60  # not the 120 s of the call in flight
    with pytest.raises(ProcessLookupError):
        os.kill(int(pid_file.read_text()), 0)  # its worker is gone


def test_commands_give_their_exit_code_and_log(tmp_path: Path) -> None:
    seen, on_result = collect()
    ok = (sys.executable, "-c", "print('hello')")
    bad = (sys.executable, "-c", "import sys; print('bad'); sys.exit(3)")
    run_tasks(
        [Command("ok", ok, tmp_path / "ok.log"), Command("bad", bad, tmp_path / "bad.log")],
        on_result,
        workers=2,
    )
    results = dict(seen)
    assert {k: r.returncode for k, r in results.items()} == {"ok": 0, "bad": 3}
    assert all(isinstance(r, CommandResult) and r.seconds > 0 for r in results.values())
    assert (tmp_path / "ok.log").read_text().splitlines() == [f"$ {' '.join(ok)}", "hello"]


def test_a_stop_lets_running_commands_stop_at_their_checkpoint(tmp_path: Path) -> None:
    mark = tmp_path / "mark"
    log = tmp_path / "long.log"

    def stop(key: Any, value: Any) -> None:
        deadline = time.monotonic() + 60
        while "running" not in log.read_text() and time.monotonic() < deadline:
            time.sleep(0.05)
        raise KeyboardInterrupt

    tasks = [
        Command("long", (sys.executable, "-c", STOPPABLE, str(mark)), log),
        Command("quick", (sys.executable, "-c", "pass"), tmp_path / "quick.log"),
        Command("never", (sys.executable, "-c", "pass"), tmp_path / "never.log"),
    ]
    with pytest.raises(KeyboardInterrupt):
        run_tasks(tasks, stop, workers=2)
    assert mark.read_text() == "stopped"  # SIGINT, and waited for until it had stopped
    assert not (tmp_path / "never.log").exists()  # nothing starts after a stop


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (("lokal",), "unknown backend 'lokal'"),
        (("local", "auto"), "--address joins a Ray cluster"),
        (("local", None, 0), "workers must be an integer >= 1"),
    ],
)
def test_a_backend_that_cannot_run_is_one_line(args: tuple, words: str) -> None:
    with pytest.raises(BackendError, match=words):
        check_backend(*args)


@pytest.mark.slow
@pytest.mark.skipif(not HAS_RAY, reason="ray is not installed")
def test_ray_runs_calls_and_stops_commands_at_their_checkpoint(tmp_path: Path) -> None:
    seen, on_result = collect()
    failures: list[Any] = []
    # Functions Ray's workers can import (this test module is not on their path).
    calls = [Call(i, pow, (i, 2)) for i in range(3)] + [Call("fails", int, ("x",))]
    run_tasks(
        calls, on_result, on_failure=lambda k, d: failures.append((k, d)), backend="ray", workers=2
    )
    assert dict(seen) == {0: 0, 1: 1, 2: 4}
    ((key, details),) = failures
    assert key == "fails" and "ValueError: invalid literal for int()" in details

    mark, log = tmp_path / "mark", tmp_path / "long.log"

    def stop(key: Any, value: Any) -> None:
        deadline = time.monotonic() + 120
        while not (log.exists() and "running" in log.read_text()):
            assert time.monotonic() < deadline
            time.sleep(0.05)
        raise KeyboardInterrupt

    tasks = [
        Command("long", (sys.executable, "-c", STOPPABLE, str(mark)), log),
        Command("quick", (sys.executable, "-c", "pass"), tmp_path / "quick.log"),
    ]
    with pytest.raises(KeyboardInterrupt):
        run_tasks(tasks, stop, backend="ray", workers=2)
    # A Ray worker blocks SIGINT; the command must not inherit that, or it never stops. A
    # cancelled Ray task's result can resolve before its command has finished (the command
    # runs in a session of its own and finishes anyway), so the mark is waited for.
    deadline = time.monotonic() + 30
    while not mark.exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert mark.read_text() == "stopped"


def test_a_command_started_with_sigint_ignored_still_stops_on_sigint(tmp_path: Path) -> None:
    """A process a shell starts in the background (nohup, &) has SIGINT ignored, and a child
    inherits that: the stop a run over seeds sends while its command starts up was lost, and
    the stop waited for ever. The command must start with SIGINT at its default."""
    import signal

    from marketsim.lab.backends import _start

    slow = (sys.executable, "-c", "import time; time.sleep(60)")
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        process = _start(Command("slow", slow, tmp_path / "slow.log"))
    finally:
        signal.signal(signal.SIGINT, previous)
    time.sleep(0.5)
    process.send_signal(signal.SIGINT)
    try:
        code = process.wait(timeout=20)
    except Exception:
        process.kill()
        raise
    assert code != 0  # KeyboardInterrupt, not the 60 s sleep
