"""``agent: process``: the protocol, the limits and faults, the sandbox and resume.

Each attack has its bot in ``tests/bots/`` (standard library only; each plays always-accept
whenever it answers). A bot runs from a copy of that folder in ``tmp_path`` (its own
writable folder). Days are horizon-4 markets; every test runs under an alarm, so a host
that hangs fails instead of blocking the suite.
"""

from __future__ import annotations

import gc
import json
import os
import shutil
import signal
import socket
import sys
import threading
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml

import agents
from agents import protocol, sandbox
from agents.process import ProcessAgent
from marketsim.env import MarketEnv
from marketsim.lab.engine import Lineup, play_day

BOTS = Path(__file__).parent / "bots"
KITS = Path(__file__).parent.parent / "examples" / "agents"
SEAT = "platform_1"
HORIZON = 4
HAS_BWRAP = sandbox.find_bwrap() is not None  # installed, and able to sandbox here


@pytest.fixture(autouse=True)
def guard():
    """Fail a test that runs past 60 s (the host must never hang)."""

    def hung(signum, frame):
        raise TimeoutError("the test hung: the host waited on a bot")

    before = signal.signal(signal.SIGALRM, hung)
    signal.alarm(60)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, before)


@pytest.fixture(scope="module")
def env():
    return MarketEnv(horizon=HORIZON)


def bot_folder(tmp_path: Path, *names: str, name: str = "bot") -> Path:
    folder = tmp_path / name
    folder.mkdir()
    for file in ("botlib.py", *names):
        shutil.copy(BOTS / file, folder / file)
    return folder


def process(env, folder: Path, *command: str, **params) -> ProcessAgent:
    params.setdefault("sandbox", "auto")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", sandbox.UnsandboxedWarning)
        return agents.make(
            "process", env=env, platform=SEAT, command=list(command), cwd=str(folder), **params
        )


def day(env, seat_agent, seed: int = 5):
    """One greedy day with ``seat_agent`` in SEAT against rule rivals; the DayStats."""
    players = {
        p: agents.make("fixed_ratio", env=env, platform=p, ratio=0.3) for p in env.possible_agents
    }
    players["platform_2"] = agents.make("threshold", env=env, platform="platform_2")
    players[SEAT] = seat_agent
    (stats,) = play_day(Lineup(env, players, SEAT), [seed])
    return stats


@pytest.fixture(scope="module")
def accept_day(env):
    """The day always_accept plays in SEAT: what every attack bot's day must equal."""
    return day(env, agents.make("always_accept", env=env, platform=SEAT))


def kinds(agent) -> list[str]:
    return [f.kind for f in agent.pop_faults()]


# --------------------------------------------------------------------------- the protocol


def test_arrays_round_trip_as_base64_float32():
    values = np.arange(12 * 7 * 7, dtype=np.float32).reshape(12, 7, 7) / 7
    text = protocol.encode_array(values)
    assert np.array_equal(protocol.decode_array(text, (12, 7, 7)), values)
    with pytest.raises(ValueError, match="bytes"):
        protocol.decode_array(text, (3,))


def test_replies_are_checked():
    low, high = np.zeros(3, np.float32), np.ones(3, np.float32)

    def reply(**fields):
        return protocol.action_of({"type": "action", **fields}, 4, low, high)

    assert reply(t=3, action=[2, 2, 2]) is None  # a late answer: not checked, discarded
    assert reply(t=4, action=[0, 0.5, 1]).tolist() == [0, 0.5, 1]
    b64 = protocol.encode_array(np.array([1, 0, 1]))
    assert reply(t=4, action_b64=b64).tolist() == [1, 0, 1]
    for fields, kind, words in (
        ({"t": 4, "action": [1, 1]}, "malformed", "2 action values"),
        ({"t": 4, "action": [1, float("nan"), 1]}, "malformed", "finite"),
        ({"t": 4, "action": [1, "1", 1]}, "malformed", "numbers"),
        ({"t": "4", "action": [1, 1, 1]}, "malformed", "integer 't'"),
        ({"t": 4, "action": [1, 1.5, 1]}, "bounds", "action[1] = 1.5 outside [0, 1]"),
    ):
        with pytest.raises(protocol.ProtocolFault, match=words.replace("[", r"\[")) as err:
            reply(**fields)
        assert err.value.kind == kind
    with pytest.raises(protocol.ProtocolFault, match="not a JSON line"):
        protocol.parse(b"hello")


def test_building_the_agent_starts_nothing(env, tmp_path):
    folder = bot_folder(tmp_path, "mirror.py")
    agent = process(env, folder, "python", "mirror.py", "seen.jsonl")
    assert agent._child is None and not (folder / "seen.jsonl").exists()
    agent.close()
    with pytest.raises(agents.ParamsError, match="command: no executable file"):
        process(env, folder, "./missing")
    with pytest.raises(agents.ParamsError, match="command: 'no-such-program-x' not found"):
        process(env, folder, "no-such-program-x")
    with pytest.raises(agents.ParamsError, match="cwd: no such folder"):
        process(env, folder / "nope", "python", "mirror.py")


def test_a_mirror_of_always_accept_plays_its_day_exactly(env, tmp_path, accept_day):
    """The protocol loses nothing: every platform's rewards and figures are always_accept's,
    and the bot saw init, begin, one act per interval and the day's end."""
    folder = bot_folder(tmp_path, "mirror.py")
    agent = process(env, folder, "python", "mirror.py", "seen.jsonl")
    agent.describe_market(platform=SEAT, horizon=HORIZON, interval_minutes=15)
    stats = day(env, agent)
    agent.end_episode()
    assert kinds(agent) == []
    assert np.array_equal(stats.per_platform["reward"], accept_day.per_platform["reward"])
    assert stats.day_rows() == accept_day.day_rows()
    agent.close()
    seen = [json.loads(line) for line in (folder / "seen.jsonl").read_text().splitlines()]
    assert [m["type"] for m in seen] == ["init", "begin", *["act"] * HORIZON, "end", "close"]
    init = seen[0]
    assert init["protocol"] == protocol.PROTOCOL and init["episode"] == 0
    assert init["platform"] == SEAT and init["horizon"] == HORIZON
    assert init["observation"]["shape"] == [12, 7, 7]
    assert init["observation"]["channels"] == list(env.observation_channels)
    assert init["grid"]["cells"] == np.asarray(env.grid.ij).tolist()
    assert init["action"]["shape"] == [env.grid.n_cells] and init["limits"]["act_timeout"] == 1.0
    assert [m["t"] for m in seen if m["type"] == "act"] == list(range(HORIZON))


def test_base64_actions_and_late_answers(env, tmp_path, accept_day):
    folder = bot_folder(tmp_path, "b64.py")
    agent = process(env, folder, "python", "b64.py")
    stats = day(env, agent)
    assert kinds(agent) == []
    assert stats.day_rows() == accept_day.day_rows()
    agent.close()


def test_a_learning_day_sends_rewards_and_fares(env, tmp_path):
    folder = bot_folder(tmp_path, "mirror.py")
    agent = process(env, folder, "python", "mirror.py", "seen.jsonl", rewards=True)
    assert agent.uses_reward_by_cell
    players = {p: agents.make("always_accept", env=env, platform=p) for p in env.possible_agents}
    players[SEAT] = agent
    (stats,) = play_day(Lineup(env, players, SEAT, learners=(SEAT,)), [5], learn=True)
    agent.end_episode()
    agent.close()
    seen = [json.loads(line) for line in (folder / "seen.jsonl").read_text().splitlines()]
    assert seen[0]["learn"] is True
    acts = [m for m in seen if m["type"] == "act"]
    end = next(m for m in seen if m["type"] == "end")
    assert "reward" not in acts[0] and all(m["explore"] for m in acts)
    rewards = [m["reward"] for m in acts[1:]] + [end["reward"]]
    assert rewards == pytest.approx(stats.per_platform["reward"][:, 0].tolist())
    fares = protocol.decode_array(end["fares"], (env.grid.n_cells,))
    assert float(fares.sum()) == pytest.approx(end["reward"], abs=1e-3)


# --------------------------------------------------------------------------- the attacks

ATTACKS = [
    # bot, its arguments, parameters, the faults recorded, in order
    ("sleeper.py", ["0.8"], {"act_timeout": 0.5}, ["timeout"]),  # answers act 2 in time
    ("exiter.py", [], {}, ["crash", "disqualified"]),
    ("garbage.py", [], {}, ["malformed"]),
    ("nan.py", [], {}, ["malformed"]),
    ("shape.py", [], {}, ["malformed"]),
    ("bounds.py", [], {}, ["bounds"]),
    ("hog.py", ["1024"], {"memory_mb": 256}, ["crash", "disqualified"]),
    ("nan.py", [], {"max_faults": 1}, ["malformed", "disqualified"]),
    pytest.param(
        "sleeper.py",
        ["0.8"],
        {"act_timeout": 1.0, "day_timeout": 0.4},
        ["day_limit"],
        marks=pytest.mark.slow,  # ~1.4 s: the day's budget, then the sleeping bot's close
    ),
    ("old_protocol.py", [], {}, ["start", "disqualified"]),
]


@pytest.mark.parametrize(("bot", "args", "params", "expected"), ATTACKS)
def test_an_attack_is_a_fault_and_the_day_is_the_fallbacks(
    env, tmp_path, accept_day, bot, args, params, expected
):
    """The fault is recorded, the day completes, and every platform's rewards are those of
    the day with the fallback (always_accept) in the seat."""
    folder = bot_folder(tmp_path, bot)
    agent = process(env, folder, "python", bot, *args, **params)
    began = time.monotonic()
    stats = day(env, agent)
    elapsed = time.monotonic() - began
    faults = agent.pop_faults()
    assert [f.kind for f in faults] == expected, faults
    assert all(f.message and "\n" not in f.message for f in faults)
    assert stats.day_rows() == accept_day.day_rows()
    assert agent.disqualified == ("disqualified" in expected)
    if agent.disqualified:
        assert agent._child is None  # killed
    if "day_timeout" in params:
        assert elapsed < params["day_timeout"] + 2.0  # the rest of the day: the fallback's
    agent.close()


def test_the_faults_say_where_and_what(env, tmp_path):
    folder = bot_folder(tmp_path, "exiter.py", "old_protocol.py")
    agent = process(env, folder, "python", "exiter.py")
    day(env, agent)
    crash, disqualified = agent.pop_faults()
    assert crash.interval == 2 and "exited with code 3" in crash.message
    assert disqualified.interval == 2 and "the fallback plays the rest" in disqualified.message
    day(env, agent)  # a disqualified bot stays out: the fallback plays, silently
    assert kinds(agent) == []
    agent = process(env, folder, "python", "old_protocol.py")
    day(env, agent)
    start = agent.pop_faults()[0]
    assert start.interval == -1
    assert "'marketsim-agent/0'" in start.message and "'marketsim-agent/1'" in start.message


def test_a_bot_that_never_gets_ready(env, tmp_path):
    agent = process(env, tmp_path, "python", "-c", "import time; time.sleep(30)", start_timeout=0.5)
    began = time.monotonic()
    agent.start()
    assert time.monotonic() - began < 3
    faults = agent.pop_faults()
    assert [f.kind for f in faults] == ["start", "disqualified"]
    assert "start_timeout" in faults[0].message
    agent.act(np.zeros(env.observation_space(SEAT).shape, np.float32))  # the fallback's


@pytest.mark.slow
def test_a_line_of_100_mb(env, tmp_path, accept_day):
    folder = bot_folder(tmp_path, "longline.py")
    agent = process(env, folder, "python", "longline.py", act_timeout=5.0)
    stats = day(env, agent)
    faults = agent.pop_faults()
    assert faults[0].kind == "malformed" and "max_line_bytes" in faults[0].message
    assert faults[0].interval == 1 and len(faults) == 1
    assert stats.day_rows() == accept_day.day_rows()
    day(env, agent)  # drained: acts 2 and 3 were answered, and again on the next day
    assert [(f.kind, f.interval) for f in agent.pop_faults()] == [("malformed", 1)]
    agent.close()


@pytest.mark.slow
def test_a_flood_on_stdout_is_read_in_bounded_pieces(env, tmp_path, accept_day):
    """A bot that writes without end: a malformed line, then timeouts while the host drains
    it (never holding more than a line's bound), then disqualified."""
    folder = bot_folder(tmp_path, "flood.py")
    agent = process(env, folder, "python", "flood.py", act_timeout=0.2, max_faults=3)
    stats = day(env, agent)
    assert kinds(agent) == ["malformed", "timeout", "timeout", "disqualified"]
    assert stats.day_rows() == accept_day.day_rows()


@pytest.mark.slow
def test_a_bot_past_its_cpu_limit_is_killed(env, tmp_path, accept_day):
    folder = bot_folder(tmp_path, "spinner.py")
    agent = process(env, folder, "python", "spinner.py", cpu_seconds=1, act_timeout=20.0)
    stats = day(env, agent)
    faults = agent.pop_faults()
    assert [f.kind for f in faults] == ["crash", "disqualified"]
    assert "killed by SIGXCPU" in faults[0].message
    assert stats.day_rows() == accept_day.day_rows()


# --------------------------------------------------------------------------- the process


def test_close_and_a_forgotten_agent_leave_no_process(env, tmp_path):
    folder = bot_folder(tmp_path, "mirror.py")
    agent = process(env, folder, "python", "mirror.py")
    agent.start()
    child = agent._child
    assert child is not None and child.alive
    agent.close()
    agent.close()
    assert child.proc.poll() is not None
    agent.begin_episode()  # playing again after close: a fresh bot, told the next episode
    assert agent._child is not None and agent._child is not child and agent._child.alive
    assert kinds(agent) == []
    agent.close()
    agent = process(env, folder, "python", "mirror.py")
    agent.start()
    child = agent._child
    del agent
    gc.collect()
    assert child.proc.poll() is not None


def test_a_message_half_written_breaks_the_stream(tmp_path):
    """A bot that stops reading: the host's write waits for its deadline only, and a
    message the pipe took in part is a broken stream (the agent disqualifies on it)."""
    from agents.child import BotFault, Child

    sleeper = ["sleep", "30"]
    child = Child(sleeper, str(tmp_path), {"PATH": os.environ["PATH"]}, None, None, 1 << 20)
    began = time.monotonic()
    with pytest.raises(BotFault) as err:
        child.send(b"x" * (1 << 20), time.monotonic() + 0.2)
    assert time.monotonic() - began < 2
    assert err.value.kind == "timeout" and err.value.broken
    child.kill()
    assert child.proc.poll() is not None


def test_a_resumed_agent_tells_its_bot_the_next_episode(env, tmp_path):
    folder = bot_folder(tmp_path, "mirror.py")
    agent = process(env, folder, "python", "mirror.py", "seen.jsonl")
    day(env, agent)
    day(env, agent)
    agent.save(tmp_path / "saved")
    agent.close()
    (folder / "seen.jsonl").unlink()
    restored = agents.load(tmp_path / "saved")
    assert restored.checkpoint_state() == {"episodes_begun": 2}
    day(env, restored)
    restored.close()
    seen = [json.loads(line) for line in (folder / "seen.jsonl").read_text().splitlines()]
    assert seen[0]["type"] == "init" and seen[0]["episode"] == 2
    assert seen[1] == {"type": "begin", "episode": 2}


# --------------------------------------------------------------------------- the sandbox


def test_without_bwrap_a_warning_or_an_error(env, tmp_path, monkeypatch):
    folder = bot_folder(tmp_path, "mirror.py")
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    monkeypatch.setattr(sandbox, "_warned", False)
    assert sandbox.find_bwrap() is None
    agent = agents.make(
        "process", env=env, platform=SEAT, command=["python", "mirror.py"], cwd=str(folder)
    )
    with pytest.warns(sandbox.UnsandboxedWarning, match="unsandboxed"):
        agent.start()
    assert kinds(agent) == []
    agent.close()
    with pytest.raises(agents.ParamsError, match="sandbox: required, but bubblewrap"):
        process(env, folder, "python", "mirror.py", sandbox="required")


def test_a_bwrap_that_cannot_sandbox_counts_as_absent(env, tmp_path, monkeypatch):
    """A container without user namespaces: bwrap is there but fails; its error is named."""
    fake = tmp_path / "bin" / "bwrap"
    fake.parent.mkdir()
    fake.write_text(
        "#!/bin/sh\necho 'bwrap: No permissions to create a new namespace' >&2\nexit 1\n"
    )
    fake.chmod(0o755)
    monkeypatch.setenv("PATH", str(fake.parent))
    monkeypatch.setattr(sandbox, "_warned", False)
    assert sandbox.find_bwrap() is None
    assert "No permissions to create a new namespace" in sandbox.why_not()
    folder = bot_folder(tmp_path, "mirror.py")
    with pytest.raises(agents.ParamsError, match="required, but .*bwrap cannot make a sandbox"):
        process(env, folder, "python", "mirror.py", sandbox="required")
    agent = agents.make(
        "process", env=env, platform=SEAT, command=["python", "mirror.py"], cwd=str(folder)
    )
    with pytest.warns(sandbox.UnsandboxedWarning, match="cannot make a sandbox here"):
        agent.start()
    assert kinds(agent) == []
    agent.close()


@pytest.fixture
def listener():
    """A TCP server on the loopback that accepts connections (the host can reach it)."""
    server = socket.create_server(("127.0.0.1", 0))
    server.settimeout(0.2)
    stop = threading.Event()

    def serve():
        while not stop.is_set():
            try:
                server.accept()[0].close()
            except OSError:
                continue

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    yield server.getsockname()[1]
    stop.set()
    thread.join()
    server.close()


def spy(env, tmp_path, port: int, mode: str) -> dict:
    mine = bot_folder(tmp_path, "spy.py", name=f"entrant_a_{mode}")
    other = tmp_path / f"entrant_b_{mode}"
    other.mkdir()
    (other / "secret.txt").write_text("their policy")
    run = tmp_path / f"run_{mode}"
    run.mkdir()
    args = ["127.0.0.1", str(port), str(other / "secret.txt"), str(run)]
    agent = process(env, mine, "python", "spy.py", *args, sandbox=mode)
    day(env, agent)
    assert kinds(agent) == []
    agent.close()
    could = json.loads((mine / "spy.json").read_text())
    could["planted"] = (run / "planted.txt").exists()
    return could


@pytest.mark.skipif(not HAS_BWRAP, reason=f"no sandbox: {sandbox.why_not()}")
def test_the_sandbox_stops_network_other_folders_and_writes(env, tmp_path, listener):
    could = spy(env, tmp_path, listener, "required")
    assert could["connect"] is False
    assert could["read"] is None
    assert could["write"] is False and could["planted"] is False
    assert could["write_own"] is True
    unboxed = spy(env, tmp_path, listener, "off")  # the same bot can do all of it outside
    assert unboxed["connect"] and unboxed["read"] == "their policy" and unboxed["planted"]


# --------------------------------------------------------------------------- the kits


def kit_agent(env, name: str) -> ProcessAgent:
    entrant = yaml.safe_load((KITS / name / "agent.yaml").read_text())
    assert entrant["agent"] == "process"
    return process(env, KITS / name, *entrant["params"]["command"])


def test_the_python_kit_plays_the_threshold_rule(env):
    agent = kit_agent(env, "python_bot")
    rule = agents.make("threshold", env=env, platform=SEAT)
    obs, _ = env.reset(seed=2)
    agent.begin_episode()
    assert np.allclose(agent.act(obs[SEAT]), rule.act(obs[SEAT]), atol=1e-6)
    assert kinds(agent) == []
    agent.close()


@pytest.mark.slow  # node's start: ~0.3 s idle, 1 s on a busy machine
@pytest.mark.skipif(shutil.which("node") is None, reason="node is not installed")
def test_the_node_kit_plays_a_day(env):
    agent = kit_agent(env, "node_bot")
    rule = agents.make("threshold", env=env, platform=SEAT)
    obs, _ = env.reset(seed=2)
    agent.begin_episode()
    assert np.allclose(agent.act(obs[SEAT]), rule.act(obs[SEAT]), atol=1e-6)
    stats = day(env, agent)
    assert kinds(agent) == [] and stats.steps == HORIZON
    agent.close()


def test_the_host_interpreter_stands_for_python():
    from agents.process import executable

    assert executable("python", Path.cwd()) == sys.executable
    assert os.path.isabs(executable("sh", Path.cwd()))


def test_a_scenario_file_enters_a_kit_by_its_folder(tmp_path):
    """From YAML alone: the kit's folder copied beside a scenario file, `cwd` relative to the
    file; without `cwd`, the file's own folder."""
    from marketsim.lab.engine import build_lineup
    from marketsim.lab.scenario import load_scenario

    shutil.copytree(KITS / "python_bot", tmp_path / "bots" / "mine")
    (tmp_path / "bots" / "mine" / "scenario.yaml").write_text(
        "market: {horizon: 4}\nplatforms:\n"
        "  platform_1: {agent: process, params: {command: [python, bot.py]}}\n"
        "  default: {agent: fixed_ratio}\n"
    )
    (tmp_path / "scenario.yaml").write_text(
        "market: {horizon: 4}\nplatforms:\n"
        "  platform_1: {agent: process, params: {command: [python, bot.py], cwd: bots/mine}}\n"
        "  default: {agent: fixed_ratio}\n"
    )
    for path in (tmp_path / "bots" / "mine" / "scenario.yaml", tmp_path / "scenario.yaml"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", sandbox.UnsandboxedWarning)
            scenario = load_scenario(path)
            assert scenario.platforms[SEAT].params["cwd"] == str(tmp_path / "bots" / "mine")
            lineup = build_lineup(scenario)
            (stats,) = play_day(lineup, [1])
        bot = lineup.agents[SEAT]
        assert kinds(bot) == [] and stats.steps == HORIZON
        bot.close()
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        "market: {horizon: 4}\nplatforms:\n"
        "  platform_1: {agent: process, params: {command: [python, bot.py], cwd: nowhere}}\n"
        "  default: {agent: fixed_ratio}\n"
    )
    with pytest.raises(ValueError, match=r"platforms\.platform_1\.params\.cwd: no such folder"):
        load_scenario(bad)


def test_the_kind_is_registered_lazily():
    """`process` is a known kind, but `import agents` does not load its machinery."""
    import subprocess

    code = "import sys, agents; print('process' in agents.kinds(), 'agents.process' in sys.modules)"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parent.parent)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert out.stdout.split() == ["True", "False"], out.stderr
    assert agents.agent_class("process") is ProcessAgent and ProcessAgent.learns


def test_a_failed_start_quotes_the_bots_last_words_from_its_log(env, tmp_path):
    folder = bot_folder(tmp_path)
    agent = process(env, folder, "python", "missing.py")
    agent.bind(log_file=tmp_path / "logs" / "bot.stderr.log")
    day(env, agent)
    start, disqualified = agent.pop_faults()
    agent.close()
    assert (start.kind, disqualified.kind) == ("start", "disqualified")
    assert start.message.startswith("closed its output: exited with code 2; its stderr: ")
    assert "missing.py" in start.message and "\n" not in start.message
