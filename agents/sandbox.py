"""Where a process agent runs: the bubblewrap sandbox's command line and the child's limits.

``wrap(command, cwd, ...)`` puts a bot's command inside ``bwrap`` (bubblewrap) where it is
found: every namespace unshared (no network: a network namespace of its own with only its own
loopback; its own PIDs, IPC, hostname), the system folders (``/usr``, ``/bin``,
``/lib``, ``/lib64``, ``/sbin``, ``/etc``), the interpreter's prefixes and the ``read_only``
paths bound read-only, its own folder (``cwd``) writable, a private ``/tmp``, a fresh
``/proc`` and ``/dev``; nothing else of the host's file system is visible (other entrants'
folders, the run folder, ``/root``, ``/work``). ``--die-with-parent``: the bot dies with
the host.

What it does not stop: the bot may read every file of the system folders it sees, use all
the CPU and memory its rlimits allow (``limits``: RLIMIT_CPU and RLIMIT_AS, no cgroup), and
measure time (timing side channels). Without bwrap the bot runs as the host's user with
the host's view of files and network; ``sandbox: auto`` warns once, ``required`` refuses.

``limited(argv, cpu_seconds, memory_mb)`` gives the child its rlimits and
``PR_SET_PDEATHSIG``, so it is killed if the host dies without closing it (the signal comes
when the host *thread* that started it ends: start bots from a thread that lives as long as
they do): by util-linux's ``prlimit`` and ``setpriv --pdeathsig`` in front of the command
where both are installed, each exec'ing the next, otherwise by a ``preexec_fn`` (``limits``).
The first keeps the spawn cheap: a ``preexec_fn`` makes ``subprocess`` fork the whole host
instead of using vfork, about 30 ms per bot in a worker that has torch loaded, against 1-2
ms; a tournament starts its bots at every match. Standard library only.
"""

from __future__ import annotations

import ctypes
import functools
import os
import resource
import shutil
import signal
import subprocess
import sys
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

SYSTEM_FOLDERS = ("/usr", "/bin", "/lib", "/lib64", "/sbin", "/etc")
_PR_SET_PDEATHSIG = 1
_warned = False


class UnsandboxedWarning(UserWarning):
    """A process agent runs without bubblewrap: with the host's files and network."""


def find_bwrap(path: str | None = None) -> str | None:
    """The ``bwrap`` executable on ``path`` (default: ``$PATH``) if it can make a sandbox
    here, else None (``why_not`` says why)."""
    found = shutil.which("bwrap", path=path)
    return found if found is not None and _works(found) is None else None


def why_not(path: str | None = None) -> str:
    """Why ``find_bwrap`` finds no sandbox: bwrap missing, or its own error (no user
    namespaces in a container, say)."""
    found = shutil.which("bwrap", path=path)
    if found is None:
        return "bubblewrap (bwrap) is not on PATH"
    return f"{found} cannot make a sandbox here ({_works(found) or 'it can'})"


@functools.cache
def _works(bwrap: str) -> str | None:
    """None if ``bwrap --unshare-all`` runs a command here, else its first line of error
    (tried once per process: ~10 ms)."""
    try:
        probe = subprocess.run(
            [bwrap, "--unshare-all", "--ro-bind", "/", "/", "--", "true"],
            capture_output=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError) as err:
        return str(err)
    if probe.returncode == 0:
        return None
    lines = probe.stderr.decode(errors="replace").strip().splitlines()
    return lines[0] if lines else f"exit code {probe.returncode}"


def warn_unsandboxed(command: Sequence[str]) -> None:
    """One warning per process that a bot runs unsandboxed (the first bot's command named)."""
    global _warned
    if _warned:
        return
    _warned = True
    warnings.warn(
        f"{why_not()}: process agents run unsandboxed, with this user's files and network "
        f"({' '.join(command)}); install bubblewrap, or set sandbox: off to silence this",
        UnsandboxedWarning,
        stacklevel=3,
    )


def prefixes(executable: str) -> list[Path]:
    """The folders an interpreter needs read-only: this Python's prefixes for the host's own
    interpreter, else the folder above the resolved executable's ``bin`` (node in ``/usr``,
    a venv's python in the venv)."""
    resolved = Path(executable).resolve()
    if resolved == Path(sys.executable).resolve() or executable == sys.executable:
        found = [Path(sys.prefix), Path(sys.base_prefix), Path(sys.executable).parent.parent]
    else:
        found = [Path(executable).parent.parent]
    found.append(resolved.parent.parent)
    out: list[Path] = []
    for p in found:
        p = p.resolve()
        if p not in out and p != Path("/"):
            out.append(p)
    return out


def wrap(
    bwrap: str,
    command: Sequence[str],
    cwd: Path,
    read_only: Sequence[Path] = (),
) -> list[str]:
    """``command`` run inside bubblewrap with its folder ``cwd`` writable (module docstring)."""
    # bwrap applies its mounts in order: /tmp, /proc and /dev first, so a bot folder or a
    # read-only path under /tmp (a test's) is bound over the private /tmp, not hidden by it.
    # No --new-session: the host starts bwrap in a session of its own already (no controlling
    # terminal to inject input into), and bwrap's children stay in its process group, which
    # the host kills as one.
    args = [bwrap, "--unshare-all", "--die-with-parent"]
    args += ["--tmpfs", "/tmp", "--proc", "/proc", "--dev", "/dev"]
    for folder in SYSTEM_FOLDERS:
        if os.path.lexists(folder):
            if os.path.islink(folder):  # merged /usr: /bin -> usr/bin
                args += ["--symlink", os.readlink(folder), folder]
            else:
                args += ["--ro-bind", folder, folder]
    extra = [*prefixes(command[0]), *(Path(p).resolve() for p in read_only)]
    for path in extra:
        if path.exists() and not _under_system(path):
            args += ["--ro-bind", str(path), str(path)]
    home = str(cwd.resolve())
    args += ["--bind", home, home]
    args += ["--chdir", home, "--setenv", "HOME", home, "--"]
    return args + list(command)


def _under_system(path: Path) -> bool:
    return any(path == Path(f) or Path(f) in path.parents for f in SYSTEM_FOLDERS)


def limited(
    argv: Sequence[str], cpu_seconds: int, memory_mb: int
) -> tuple[list[str], Callable[[], None] | None]:
    """The command line and ``preexec_fn`` that start ``argv`` with its limits (module
    docstring): ``prlimit`` and ``setpriv`` in front of it and no ``preexec_fn`` where both
    are found, else ``argv`` as given and ``limits``."""
    prlimit, setpriv = _util_linux()
    if prlimit is None or setpriv is None:
        return list(argv), limits(cpu_seconds, memory_mb)
    memory = memory_mb * 1024 * 1024
    return [
        prlimit,
        f"--cpu={cpu_seconds}:{cpu_seconds + 1}",  # SIGXCPU at the soft limit, SIGKILL at hard
        f"--as={memory}:{memory}",
        "--",
        setpriv,
        "--pdeathsig",
        "KILL",
        "--",
        *argv,
    ], None


@functools.cache
def _util_linux() -> tuple[str | None, str | None]:
    """util-linux's ``prlimit`` and ``setpriv`` if both work here (once per process)."""
    found = shutil.which("prlimit"), shutil.which("setpriv")
    if None in found:
        return None, None
    try:
        probe = subprocess.run(
            [found[0], "--cpu=60", "--", found[1], "--pdeathsig", "KILL", "--", "true"],
            capture_output=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return None, None
    return found if probe.returncode == 0 else (None, None)


def limits(cpu_seconds: int, memory_mb: int) -> Callable[[], None]:
    """The child's ``preexec_fn``: RLIMIT_CPU (s), RLIMIT_AS (MiB), and SIGKILL when the
    host dies (``PR_SET_PDEATHSIG``, Linux; skipped where ``prctl`` is absent)."""
    memory = memory_mb * 1024 * 1024
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):  # pragma: no cover (not Linux)
        prctl = None

    def apply() -> None:
        # SIGXCPU at the soft limit (the bot may catch it and exit cleanly), SIGKILL a
        # second later at the hard one
        resource.setrlimit(resource.RLIMIT_CPU, (cpu_seconds, cpu_seconds + 1))
        resource.setrlimit(resource.RLIMIT_AS, (memory, memory))
        if prctl is not None:
            prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)

    return apply
