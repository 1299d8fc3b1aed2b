"""``agent: process``: a bot in any language, run as a child process speaking a line protocol.

The host starts the bot's ``command`` (lazily: on the first ``begin_episode``, ``act`` or an
explicit ``start()``, so building the agent to check a scenario starts nothing), sends it
``init`` and waits for ``ready``; then, each interval, an ``act`` message with the observation,
and it answers with an action (``agents.protocol``; ``docs/agents.md``, "Process agents").

Limits (each a parameter of ``ProcessParams``): time to start, per act and per day (wall
clock, enforced with deadlines on non-blocking pipes: the host never blocks on the bot),
CPU time and address space (rlimits), the length of a line the host reads. The bot's stderr
goes to the file a host binds (``bind(log_file=...)``), else to /dev/null; never to a pipe
that could fill. The bot's environment is ``PATH``, ``LANG``, ``LC_ALL``, ``TZ`` and ``HOME``
(its folder): none of the host's other variables, which may hold secrets.

Faults: a timeout, a crash (end of its output, its exit), a malformed reply (not JSON, another
type, the wrong shape, NaN or inf), an out-of-bounds action, and a day over its time budget
each become an ``agents.Fault``; the interval is played by the fallback agent (``fallback``,
or the one a host binds), which also sees every ``begin_episode``. After ``max_faults`` faults,
or once the process is dead, the bot is disqualified (one ``disqualified`` fault), killed, and
the fallback plays every interval left. A day over ``day_timeout`` is played by the fallback
to its end; the next day the bot plays again. Nothing the bot does makes ``act``,
``begin_episode`` or ``end_episode`` raise or hang.

Sandbox: ``agents.sandbox`` (bubblewrap where found). Resume: ``checkpoint_state`` holds the
episodes begun, so a restored agent's bot is told in ``init`` which episode comes next.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
import weakref
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces
from pydantic import Field, ValidationInfo

from agents import protocol, sandbox
from agents.base import Agent, AgentParams, Fault, ObservationLayout, kinds, make, register
from agents.child import BotFault, Child, last_words, reap
from marketsim.schema import (
    Choice,
    ConfigError,
    Flag,
    Integer,
    Number,
    Rule,
    Text,
    base_dir,
    check_text,
    rule_type,
    settle,
    type_name,
    unknown_message,
)

PYTHON_WORDS = ("python", "python3")  # the host's own interpreter (sys.executable)
CLOSE_GRACE = 1.0  # s a bot has to exit after "close" before it is killed
_ENV_KEPT = ("PATH", "LANG", "LC_ALL", "TZ")


def _strings(*, empty: bool) -> Any:
    """A list of non-empty strings (non-empty itself unless ``empty``)."""

    def check(value: Any) -> list[str]:
        if not isinstance(value, list | tuple) or not (value or empty):
            what = "list of strings" if empty else "non-empty list of strings"
            raise ConfigError("", f"must be a {what}, got {type_name(value)}")
        out = []
        for k, item in enumerate(value):
            try:
                out.append(check_text(item))
            except ConfigError as err:
                raise ConfigError(f"[{k}]", err.problem) from None
        return out

    return rule_type(Rule("list of strings", "" if empty else "non-empty", check), list[str])


class ProcessParams(AgentParams):
    """``process``'s parameters: the command, its folder, its limits and its fallback."""

    command: _strings(empty=False) = Field(
        description="the bot's command line, e.g. `[python, bot.py]`; a first word `python` "
        "or `python3` is the host's own interpreter; a relative program path is relative to "
        "`cwd`",
    )
    cwd: Text(optional=True) = Field(
        None,
        description="the bot's folder (writable in the sandbox), relative to the YAML file's "
        "folder; must exist",
        json_schema_extra={"shown": "the YAML file's folder"},
    )
    start_timeout: Number(0, low_open=True) = Field(
        10.0, description="s (wall clock) from start to the bot's `ready`"
    )
    act_timeout: Number(0, low_open=True) = Field(
        1.0, description="s (wall clock) for one act's answer"
    )
    day_timeout: Number(0, low_open=True) = Field(
        60.0,
        description="s (wall clock) for all of one day's acts; past it the fallback plays the "
        "rest of the day",
    )
    cpu_seconds: Integer(1) = Field(3600, description="CPU seconds of the bot (RLIMIT_CPU)")
    memory_mb: Integer(16) = Field(
        2048, description="address space of the bot, MiB (RLIMIT_AS; node 20 needs ~1 GiB)"
    )
    max_line_bytes: Integer(256) = Field(
        1 << 20, description="longest line the host reads from the bot, bytes"
    )
    max_faults: Integer(1) = Field(
        10, description="faults after which the bot is disqualified for the rest of the match"
    )
    fallback: Text() = Field(
        "always_accept",
        description="agent kind that plays a faulted interval (a host may bind another)",
    )
    sandbox: Choice(("auto", "required", "off")) = Field(
        "auto",
        description="`auto`: in bubblewrap where `bwrap` is found, else with a warning; "
        "`required`: an error without it; `off`: never",
    )
    read_only: _strings(empty=True) = Field(
        default_factory=list,
        description="more paths the sandbox shows read-only (e.g. a venv), relative to the "
        "YAML file's folder",
        json_schema_extra={"shown": "`[]`"},
    )
    rewards: Flag() = Field(
        False,
        description="send the last reward and the fares per cell with each act of a learning "
        "day (for bots that learn)",
    )

    @classmethod
    def _resolve(cls, model: Any, info: ValidationInfo, given: Any) -> Any:
        base = base_dir(info)
        cwd = (base / Path(model.cwd or ".").expanduser()).resolve()
        if not cwd.is_dir():
            raise ConfigError("cwd", f"no such folder: {cwd}")
        executable(model.command[0], cwd)  # raises ConfigError under "command"
        if model.fallback == "process":
            raise ConfigError("fallback", "must be an in-process kind, not 'process'")
        if model.fallback not in kinds():
            raise ConfigError("fallback", unknown_message(model.fallback, kinds(), "agent kind"))
        if model.sandbox == "required" and sandbox.find_bwrap() is None:
            raise ConfigError("sandbox", f"required, but {sandbox.why_not()}")
        read_only = [str((base / Path(p).expanduser()).resolve()) for p in model.read_only]
        return settle(model, cwd=str(cwd), read_only=read_only)


def executable(first: str, cwd: Path) -> str:
    """The program a command's first word names: ``sys.executable`` for ``python``, a path
    relative to ``cwd``, or a name on ``PATH``.

    Raises:
        ConfigError: under ``command``, if there is no such program.
    """
    if first in PYTHON_WORDS:
        return sys.executable
    if os.sep in first:
        path = (cwd / Path(first).expanduser()).resolve()
        if not (path.is_file() and os.access(path, os.X_OK)):
            raise ConfigError("command", f"no executable file {path}")
        return str(path)
    found = shutil.which(first)
    if found is None:
        raise ConfigError("command", f"{first!r} not found on PATH")
    return found


@register("process")
class ProcessAgent(Agent):
    """A bot run as a child process (module docstring). Parameters: ``ProcessParams``."""

    learns = True  # a bot may learn from rewards; with learn: false it only acts
    Params = ProcessParams

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        seed: int | None = None,
        layout: ObservationLayout | None = None,
        **params: Any,
    ) -> None:
        super().__init__(observation_space, action_space, seed, layout, **params)
        cfg = self.config
        self._argv = [executable(cfg.command[0], Path(cfg.cwd)), *cfg.command[1:]]
        self._own_fallback = make(
            cfg.fallback, observation_space, action_space, seed=seed, layout=layout
        )
        self._fallback: Agent = self._own_fallback
        self._log_file: Path | None = None
        self.market: dict[str, Any] = {"platform": None, "horizon": None, "interval_minutes": None}
        self._child: Child | None = None
        self._finalizer: Any = None
        self._tried = False  # start attempted
        self._episodes = 0  # episodes begun (the next one's index)
        self._episode: int | None = None  # the episode in play, until its end is sent
        self._t = 0
        self._day_used = 0.0  # s of the day's acts
        self._day_over = False
        self._pending: tuple[float, np.ndarray | None] | None = None  # reward, fares per cell
        self._faults: list[Fault] = []
        self._fault_count = 0
        self._disqualified = False
        self._low = np.asarray(action_space.low, dtype=np.float32)
        self._high = np.asarray(action_space.high, dtype=np.float32)

    # --- what a host tells it -------------------------------------------------------------

    @property
    def uses_reward_by_cell(self) -> bool:
        return bool(self.config.rewards)

    def bind(self, *, log_file: Path | None = None, fallback: Agent | None = None) -> None:
        if log_file is not None:
            self._log_file = Path(log_file)
        if fallback is not None:
            self._fallback = fallback

    def describe_market(
        self,
        *,
        platform: str | None = None,
        horizon: int | None = None,
        interval_minutes: float | None = None,
    ) -> None:
        """What ``init`` says of the seat beyond the spaces (null where not told): the lab and
        ``agents.make(..., env=..., platform=...)`` call it once the agent is built."""
        self.market = {
            "platform": platform,
            "horizon": horizon,
            "interval_minutes": interval_minutes,
        }

    @property
    def disqualified(self) -> bool:
        return self._disqualified

    def pop_faults(self) -> list[Fault]:
        faults, self._faults = self._faults, []
        return faults

    # --- the process ----------------------------------------------------------------------

    def start(self) -> None:
        """Start the bot and wait for its ``ready`` (at most ``start_timeout``); a failure is a
        ``start`` fault and disqualifies it. Once per agent: a second call does nothing."""
        if self._tried:
            return
        self._tried = True
        cfg = self.config
        argv = list(self._argv)
        bwrap = sandbox.find_bwrap() if cfg.sandbox != "off" else None
        if bwrap is not None:
            argv = sandbox.wrap(bwrap, argv, Path(cfg.cwd), [Path(p) for p in cfg.read_only])
        elif cfg.sandbox == "required":
            self._start_failed(f"sandbox: required, but {sandbox.why_not()}")
            return
        elif cfg.sandbox == "auto":
            sandbox.warn_unsandboxed(cfg.command)
        env = {k: os.environ[k] for k in _ENV_KEPT if k in os.environ}
        env["HOME"] = cfg.cwd
        log: Any = subprocess.DEVNULL
        try:
            if self._log_file is not None:
                self._log_file.parent.mkdir(parents=True, exist_ok=True)
                log = open(self._log_file, "ab")  # noqa: SIM115 (held by the finalizer)
            argv, preexec = sandbox.limited(argv, cfg.cpu_seconds, cfg.memory_mb)
            child = Child(
                argv, cfg.cwd, env, log, preexec, cfg.max_line_bytes, sandboxed=bwrap is not None
            )
        except (OSError, subprocess.SubprocessError) as err:  # the latter: preexec_fn failed
            if log is not subprocess.DEVNULL:
                log.close()
            self._start_failed(f"could not start {' '.join(cfg.command)}: {err}")
            return
        self._child = child
        self._finalizer = weakref.finalize(self, reap, child, log)
        deadline = time.monotonic() + cfg.start_timeout
        try:
            child.send(protocol.line(self._init_message()), deadline)
            protocol.check_ready(protocol.parse(child.readline(deadline)))
        except (BotFault, protocol.ProtocolFault) as err:
            kind = getattr(err, "kind", "")
            why = f"no 'ready' within start_timeout ({cfg.start_timeout:g} s)"
            self._start_failed(why if kind == "timeout" else str(err))

    def _init_message(self) -> dict[str, Any]:
        cfg = self.config
        lay = self.layout
        return protocol.init_message(
            platform=self.market["platform"],
            observation_shape=tuple(self.observation_space.shape or ()),
            channels=None if lay is None else lay.channels,
            action_shape=tuple(self.action_space.shape),
            action_low=self._low,
            action_high=self._high,
            grid_shape=None if lay is None else tuple(lay.shape),
            cells=None if lay is None else lay.cell_ij,
            interval_minutes=self.market["interval_minutes"],
            horizon=self.market["horizon"],
            limits={
                name: getattr(cfg, name)
                for name in (
                    "start_timeout",
                    "act_timeout",
                    "day_timeout",
                    "cpu_seconds",
                    "memory_mb",
                    "max_line_bytes",
                    "max_faults",
                )
            },
            episode=self._episodes,
            learn=bool(cfg.rewards),
        )

    def _start_failed(self, message: str) -> None:
        said = last_words(self._log_file)  # why, in the bot's own words, where it wrote them
        self._record("start", -1, f"{message}; its stderr: {said}" if said else message)
        self._disqualify(-1, "did not start")

    def _record(self, kind: str, interval: int, message: str) -> None:
        self._faults.append(Fault(kind, interval, message))
        self._fault_count += kind != "disqualified"

    def _fault(self, err: BotFault | protocol.ProtocolFault, interval: int) -> None:
        """Record a fault of an exchange; disqualify on a dead or broken bot, or too many."""
        self._record(err.kind, interval, str(err))
        if err.kind == "crash" or getattr(err, "broken", False):
            gone = "its process is gone" if err.kind == "crash" else "its input is broken"
            self._disqualify(interval, gone)
        elif self._fault_count >= self.config.max_faults:
            self._disqualify(interval, f"{self._fault_count} faults (max_faults)")

    def _disqualify(self, interval: int, why: str) -> None:
        if self._disqualified:
            return
        self._disqualified = True
        self._record("disqualified", interval, f"{why}: the fallback plays the rest")
        self._stop(grace=0.0)

    def _stop(self, grace: float) -> None:
        if self._child is None:
            return
        child, self._child = self._child, None
        if grace > 0 and child.alive:
            try:
                child.send(protocol.line({"type": "close"}), time.monotonic() + 0.1)
            except BotFault:
                grace = 0.0
        child.kill(grace)
        if self._finalizer is not None:
            self._finalizer()  # closes the log; the process is gone already

    def close(self) -> None:
        """Send ``close`` (after the open episode's ``end``), give the bot ``CLOSE_GRACE`` s to
        exit, kill its process group. Safe twice; a later ``begin_episode`` starts a new bot."""
        if self._child is not None and self._episode is not None:
            self._send_end()
        self._stop(grace=CLOSE_GRACE)
        # A closed agent that plays again starts a fresh bot (told the next episode), unless
        # it was disqualified: then the fallback plays on.
        self._tried = self._disqualified

    # --- episodes and acts ----------------------------------------------------------------

    def _exchange_ok(self) -> bool:
        if not self._tried:
            self.start()
        return self._child is not None and not self._disqualified

    def _message(self, data: dict[str, Any], interval: int) -> None:
        """Send a message that needs no answer; a failure is a fault at ``interval``."""
        if self._child is None:
            return
        try:
            self._child.send(protocol.line(data), time.monotonic() + self.config.act_timeout)
        except BotFault as err:
            self._fault(err, interval)

    def begin_episode(self) -> None:
        if self._episode is not None:  # a greedy day has no end_episode: its end goes now
            self._send_end()
        alive = self._exchange_ok()  # first: init names this episode as the next
        self._episode = self._episodes
        self._episodes += 1
        self._t = 0
        self._day_used = 0.0
        self._day_over = False
        self._pending = None
        self._fallback.begin_episode()
        if alive:
            assert self._child is not None
            self._child.discard_pending()
            self._message({"type": "begin", "episode": self._episode}, -1)

    def end_episode(self) -> dict[str, float]:
        if self._episode is not None:
            self._send_end()
        return {}

    def _send_end(self) -> None:
        message: dict[str, Any] = {"type": "end", "episode": self._episode}
        self._add_reward(message)
        self._episode = None
        if self._child is not None and not self._disqualified:
            self._message(message, -1)

    def _add_reward(self, message: dict[str, Any]) -> None:
        if self._pending is not None:
            reward, fares = self._pending
            message["reward"] = reward
            if fares is not None:
                message["fares"] = protocol.encode_array(fares)
            self._pending = None

    def observe(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: float,
        next_obs: np.ndarray,
        terminated: bool,
        truncated: bool,
        reward_by_cell: np.ndarray | None = None,
    ) -> dict[str, float]:
        """Keep the reward (and fares per cell) for the next act or the day's end."""
        if self.config.rewards:
            self._pending = (float(reward), reward_by_cell)
        return {}

    def act(self, obs: np.ndarray, explore: bool = False) -> np.ndarray:
        t = self._t
        self._t += 1
        if self._day_over or not self._exchange_ok():
            return self._fallback.act(obs, explore)
        child = self._child
        assert child is not None
        cfg = self.config
        if self._pending is None:
            data = protocol.act_line(t, obs, bool(explore))
        else:
            message = {"type": "act", "t": t, "obs": protocol.encode_array(obs)}
            message["explore"] = bool(explore)
            self._add_reward(message)
            data = protocol.line(message)
        budget = cfg.day_timeout - self._day_used
        day_bound = budget <= cfg.act_timeout
        if budget <= 0:  # the acts so far used the day's budget up, to the microsecond
            return self._day_limit(t, obs, explore)
        began = time.monotonic()
        deadline = began + min(cfg.act_timeout, budget)
        try:
            child.send(data, deadline)
            while True:
                action = protocol.action_of(
                    protocol.parse(child.readline(deadline)), t, self._low, self._high
                )
                if action is not None:  # None: a late answer to an earlier act
                    return action
        except (BotFault, protocol.ProtocolFault) as err:
            if err.kind == "timeout" and day_bound and not getattr(err, "broken", False):
                return self._day_limit(t, obs, explore)
            if err.kind == "timeout":
                err.args = (f"{err} (act_timeout {cfg.act_timeout:g} s)",)
            self._fault(err, t)
            return self._fallback.act(obs, explore)
        finally:
            self._day_used += time.monotonic() - began

    def _day_limit(self, t: int, obs: np.ndarray, explore: bool) -> np.ndarray:
        """The day's budget is spent: a ``day_limit`` fault, the fallback to the day's end."""
        self._day_over = True
        timeout = self.config.day_timeout
        message = (
            f"the day's acts took over day_timeout ({timeout:g} s): the fallback plays the rest"
        )
        self._fault(BotFault("day_limit", message + " of the day"), t)
        return self._fallback.act(obs, explore)

    # --- resume ---------------------------------------------------------------------------

    def checkpoint_state(self) -> dict[str, Any]:
        """The episodes begun: a restored agent's bot is told the next one in ``init``."""
        return {"episodes_begun": self._episodes}

    def restore_state(self, saved: Any) -> None:
        self._episodes = int(saved.state.get("episodes_begun", 0))
