"""The running bot of a process agent: its child process, and its pipes read and written
against deadlines (``agents.process`` drives it; ``agents.sandbox`` builds its command line).

Reads are non-blocking (``poll``) into a buffer, never a blocking ``readline``; a line over
``max_line`` bytes is a ``malformed`` fault and the rest of it is drained and dropped as it
comes, each read bounded by its deadline. Writes are non-blocking too. The process has its
own process group (``start_new_session``), killed as one. Standard library only.
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import time
from typing import Any

# s the host polls for its bot's answer, yielding the CPU, before it sleeps in poll(): a host
# asleep when the answer comes wakes ~0.3 ms later on these machines, per act (a tournament of
# the Python kit: 1.66x the in-process rules' wall time without it, 1.48x with it).
SPIN = 0.002


class BotFault(Exception):
    """What went wrong with the bot in one exchange: a ``Fault`` kind and a message."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


class Child:
    """The running bot: its process, and its pipes read and written against deadlines.

    Reads: non-blocking, ``poll``, into a buffer; a line over ``max_line`` bytes is a
    ``malformed`` fault and the rest of it is drained and dropped as it comes (each read
    bounded by its deadline). Writes: non-blocking too; a message the bot does not take by
    the deadline is a ``timeout``.
    """

    def __init__(
        self,
        argv: list[str],
        cwd: str,
        env: dict[str, str],
        stderr: Any,
        preexec: Any,
        max_line: int,
        sandboxed: bool = False,
    ) -> None:
        self.proc = subprocess.Popen(
            argv,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=stderr,
            cwd=cwd,
            env=env,
            start_new_session=True,  # its own process group, killed as one
            preexec_fn=preexec,
            close_fds=True,
            bufsize=0,
        )
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.w = self.proc.stdin.fileno()
        self.r = self.proc.stdout.fileno()
        os.set_blocking(self.w, False)
        os.set_blocking(self.r, False)
        self.read_poll = select.poll()
        self.read_poll.register(self.r, select.POLLIN)
        self.write_poll = select.poll()
        self.write_poll.register(self.w, select.POLLOUT)
        self.max_line = max_line
        self.buffer = bytearray()
        self.draining = False  # inside a line that was too long
        self.sandboxed = sandboxed  # argv runs the bot inside bwrap
        self.killed = False  # its group killed once: never again (its id may be reused)

    def send(self, data: bytes, deadline: float) -> None:
        """Write ``data`` whole by ``deadline``.

        Raises:
            BotFault: ``crash`` (its stdin closed) or ``timeout``; a message written in part
                is ``fatal`` (the stream is broken): ``timeout`` with ``broken`` set.
        """
        view = memoryview(data)
        while view:
            try:
                view = view[os.write(self.w, view) :]
                continue
            except BlockingIOError:
                pass
            except OSError:  # BrokenPipeError and kin: it is gone
                raise BotFault("crash", self.exit_text("closed its input")) from None
            if not self._wait(self.write_poll, deadline):
                fault = BotFault("timeout", "did not read its input in time")
                fault.broken = len(view) < len(data)  # type: ignore[attr-defined]
                raise fault

    def readline(self, deadline: float) -> bytes:
        """The next line (without its newline) by ``deadline``.

        Raises:
            BotFault: ``timeout``, ``crash`` (end of output) or ``malformed`` (too long).
        """
        while True:
            newline = self.buffer.find(b"\n")
            if self.draining:
                if newline >= 0:
                    del self.buffer[: newline + 1]
                    self.draining = False
                    continue
                self.buffer.clear()
            elif newline > self.max_line or (newline < 0 and len(self.buffer) > self.max_line):
                if newline >= 0:
                    del self.buffer[: newline + 1]
                else:
                    self.buffer.clear()
                    self.draining = True
                raise BotFault("malformed", f"a line longer than max_line_bytes ({self.max_line})")
            elif newline >= 0:
                raw = bytes(self.buffer[:newline])
                del self.buffer[: newline + 1]
                return raw
            if not self._wait(self.read_poll, deadline):
                raise BotFault("timeout", "no answer in time")
            try:
                chunk = os.read(self.r, 1 << 20 if self.draining else 1 << 16)
            except BlockingIOError:
                continue
            except OSError as err:
                raise BotFault("crash", self.exit_text(f"its output failed ({err})")) from None
            if not chunk:
                raise BotFault("crash", self.exit_text("closed its output"))
            self.buffer += chunk

    def discard_pending(self) -> None:
        """Drop what the bot wrote that nobody waits for (late answers), without waiting."""
        try:
            while self.read_poll.poll(0):
                chunk = os.read(self.r, 1 << 20)
                if not chunk:
                    return
                self.buffer += chunk
                if len(self.buffer) > 4 * self.max_line:
                    break
        except OSError:
            return
        cut = self.buffer.rfind(b"\n")
        if cut >= 0 and not self.draining:
            del self.buffer[: cut + 1]

    @staticmethod
    def _wait(poller: Any, deadline: float) -> bool:
        spin_until = time.monotonic() + SPIN
        while time.monotonic() < spin_until:
            if poller.poll(0):
                return True
            os.sched_yield()
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return False
        return bool(poller.poll(max(1, int(remaining * 1000 + 0.999))))

    def exit_text(self, what: str) -> str:
        """``what``, with the exit status if the process has ended (or ends within 0.2 s)."""
        try:
            code = self.proc.wait(timeout=0.2)
        except subprocess.TimeoutExpired:
            return what
        if code < 0:
            return f"{what}: killed by {_signal_name(-code)}"
        if code > 128 and self.sandboxed:  # bwrap exits 128 + n when its bot died of signal n
            return f"{what}: killed by {_signal_name(code - 128)}"
        return f"{what}: exited with code {code}"

    @property
    def alive(self) -> bool:
        return self.proc.poll() is None

    def kill(self, grace: float = 0.0) -> None:
        """Wait up to ``grace`` s for it to exit, then kill its process group; close pipes."""
        proc = self.proc
        if self.killed:
            return
        self.killed = True
        if proc.poll() is None and grace > 0:
            _wait_exit(proc, grace)
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        _wait_exit(proc, 5.0)  # SIGKILL: at once, unless the kernel is very busy
        for pipe in (proc.stdin, proc.stdout):
            try:
                pipe.close()  # type: ignore[union-attr]
            except OSError:
                pass


def last_words(log: Any, limit: int = 300) -> str:
    """The last non-empty line a bot wrote to its stderr log file (``log``: a path, or None),
    cut to ``limit`` characters; "" if there is none."""
    if log is None:
        return ""
    try:
        with open(log, "rb") as fh:
            fh.seek(max(0, os.fstat(fh.fileno()).st_size - 4096))
            lines = fh.read().decode("utf-8", "replace").strip().splitlines()
    except OSError:
        return ""
    return lines[-1].strip()[:limit] if lines else ""


def _wait_exit(proc: subprocess.Popen, timeout: float) -> None:
    """Wait up to ``timeout`` s for ``proc`` to exit, woken the moment it does (a pidfd in a
    poll: ``Popen.wait(timeout=)`` sleeps in steps of up to 50 ms, which a tournament of short
    matches pays at every bot's exit)."""
    if proc.poll() is not None:
        return
    try:
        fd = os.pidfd_open(proc.pid)
    except (AttributeError, OSError):  # not Linux >= 5.3: Popen's own wait
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            pass
        return
    try:
        poller = select.poll()
        poller.register(fd, select.POLLIN)
        poller.poll(timeout * 1000)
    finally:
        os.close(fd)
    proc.poll()  # reaps it if it exited


def _signal_name(number: int) -> str:
    try:
        return signal.Signals(number).name
    except ValueError:
        return f"signal {number}"


def reap(child: Child, log: Any) -> None:
    """Kill a bot its agent no longer holds (``weakref.finalize``), close its log."""
    child.kill()
    if log is not None and log is not subprocess.DEVNULL:
        log.close()
