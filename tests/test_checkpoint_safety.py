"""Checkpoints are data: loading one runs none of its content, and damage is named.

Every place a checkpoint could carry a pickle gets one whose unpickling would create a marker
file; the marker must stay absent. An attacker can rewrite the manifest too, so each planted
file is listed with its true size and hash: the formats themselves must refuse the pickle.
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

import agents
from agents.checkpoint import CheckpointError, UntrustedCheckpointWarning
from marketsim import MarketEnv
from marketsim.lab.scenario import Scenario, ScenarioError
from marketsim.manifest import write_manifest

SMALL = {"hidden_channels": 4, "buffer_size": 200, "batch_size": 4, "learning_starts": 4}


class _Payload:
    """Unpickling this runs ``touch MARKER``."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _trained(kind: str = "pi_ddpg") -> tuple[agents.Agent, np.ndarray]:
    env = MarketEnv(horizon=5)
    obs, _ = env.reset(seed=1)
    agent = agents.make(kind, env=env, platform="platform_1", seed=2, **SMALL)
    agent.begin_episode()
    o = obs["platform_1"]
    for _ in range(5):
        actions = {p: np.full(37, 0.3, np.float32) for p in env.possible_agents}
        actions["platform_1"] = agent.act(o, explore=True)
        nxt, rew, term, trunc, _ = env.step(actions)
        p = "platform_1"
        agent.observe(o, actions[p], rew[p], nxt[p], term[p], trunc[p])
        o = nxt[p]
    agent.end_episode()
    return agent, o


def _reseal(folder: Path) -> None:
    """Rewrite the manifest to match the (planted) files, as an attacker could."""
    manifest = json.loads((folder / "manifest.json").read_text())
    write_manifest(folder, **{k: v for k, v in manifest.items() if k != "files"})


def _old_format(agent: agents.Agent, folder: Path, config_extra: object = None) -> None:
    """``agent`` saved as format 2 did: kind.txt, config.pkl, networks.pt, state.pkl."""
    folder.mkdir()
    state = agent.state_dict()
    (folder / "kind.txt").write_text(agent.kind + "\n")
    config = {
        "observation_space": agent.observation_space,
        "action_space": agent.action_space,
        "seed": agent.seed,
        "layout": agent.layout,
        "params": agent.params,
    }
    with open(folder / "config.pkl", "wb") as fh:
        pickle.dump(config if config_extra is None else config_extra, fh)
    torch.save(state.pop("networks"), folder / "networks.pt")
    with open(folder / "state.pkl", "wb") as fh:
        pickle.dump(state, fh)


def test_a_saved_learner_is_data_only_and_loads_back_exactly(tmp_path: Path) -> None:
    agent, obs = _trained()
    agent.save(tmp_path / "a")
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == [
        "agent.json",
        "arrays.npz",
        "manifest.json",
        "networks.pt",
    ]
    back = agents.load(tmp_path / "a")
    assert np.array_equal(back.act(obs), agent.act(obs))
    assert (back.episode, back.updates, len(back.replay)) == (1, agent.updates, 5)
    json.loads((tmp_path / "a" / "agent.json").read_text())  # plain JSON


@pytest.mark.parametrize("place", ["networks.pt", "arrays.npz"])
def test_a_pickle_planted_in_a_new_checkpoint_never_runs(place: str, tmp_path: Path) -> None:
    agent, _ = _trained()
    folder = tmp_path / "a"
    agent.save(folder)
    marker = tmp_path / "ran"
    if place == "networks.pt":
        torch.save({"actor": _Payload(marker)}, folder / place)
    else:
        np.savez(folder / place, evil=np.array([_Payload(marker)], dtype=object))
    _reseal(folder)
    with pytest.raises(CheckpointError) as caught:
        agents.load(folder)
    assert str(folder / place) in str(caught.value) and "\n" not in str(caught.value)
    assert not marker.exists()


@pytest.mark.parametrize("place", ["config.pkl", "state.pkl", "rule file"])
def test_an_old_pickle_checkpoint_is_refused_unless_trusted(place: str, tmp_path: Path) -> None:
    marker = tmp_path / "ran"
    agent, _ = _trained()
    if place == "rule file":
        path = tmp_path / "rule.pkl"
        path.write_bytes(pickle.dumps({"kind": "fixed_ratio", "agent": _Payload(marker)}))
    else:
        path = tmp_path / "old"
        _old_format(agent, path)
        (path / place).write_bytes(pickle.dumps(_Payload(marker)))
    with pytest.raises(CheckpointError, match="old checkpoint format.*trusted=True"):
        agents.load(path)
    assert not marker.exists()


def test_a_trusted_old_checkpoint_loads_with_a_warning_and_saves_as_the_new_format(
    tmp_path: Path,
) -> None:
    agent, obs = _trained()
    _old_format(agent, tmp_path / "old")
    with pytest.warns(UntrustedCheckpointWarning, match="old pickle-based checkpoint"):
        back = agents.load(tmp_path / "old", trusted=True)
    assert np.array_equal(back.act(obs), agent.act(obs))
    back.save(tmp_path / "new")
    assert np.array_equal(agents.load(tmp_path / "new").act(obs), agent.act(obs))


def test_the_environment_variable_trusts_old_checkpoints(tmp_path: Path, monkeypatch) -> None:
    agent, _ = _trained()
    _old_format(agent, tmp_path / "old")
    monkeypatch.setenv("MARKETSIM_TRUST_CHECKPOINTS", "1")
    with pytest.warns(UntrustedCheckpointWarning):
        assert agents.load(tmp_path / "old").kind == "pi_ddpg"


@pytest.mark.parametrize("how", ["truncated", "zeroed", "bit-flipped", "missing"])
def test_a_damaged_file_is_named(how: str, tmp_path: Path) -> None:
    agent, _ = _trained()
    agent.save(tmp_path / "a")
    target = tmp_path / "a" / "arrays.npz"
    data = target.read_bytes()
    if how == "truncated":
        target.write_bytes(data[:100])
    elif how == "zeroed":
        target.write_bytes(bytes(len(data)))
    elif how == "bit-flipped":
        target.write_bytes(data[:50] + bytes([data[50] ^ 1]) + data[51:])
    else:
        target.unlink()
    with pytest.raises(CheckpointError) as caught:
        agents.load(tmp_path / "a")
    message = str(caught.value)
    assert message.startswith(str(target)) and "\n" not in message


def _scenario_with_checkpoint(tmp_path: Path, checkpoint: Path, kind: str) -> dict:
    return {
        "market": {"horizon": 5},
        "platforms": {
            "platform_1": {"agent": kind, "checkpoint": str(checkpoint)},
            "default": {"agent": "fixed_ratio"},
        },
    }


def test_scenario_checkpoints_are_checked_at_load(tmp_path: Path) -> None:
    agent, _ = _trained("ddpg")
    agent.save(tmp_path / "ddpg")
    ok = Scenario.from_dict(_scenario_with_checkpoint(tmp_path, tmp_path / "ddpg", "ddpg"))
    assert ok.platforms["platform_1"].checkpoint == str(tmp_path / "ddpg")

    def error(data: dict) -> str:
        with pytest.raises(ScenarioError) as caught:
            Scenario.from_dict(data)
        assert "\n" not in str(caught.value)
        return str(caught.value)

    wrong_kind = error(_scenario_with_checkpoint(tmp_path, tmp_path / "ddpg", "pi_ddpg"))
    assert wrong_kind.startswith("platforms.platform_1.checkpoint: ")
    assert "holds a 'ddpg' agent, expected 'pi_ddpg'" in wrong_kind

    (tmp_path / "empty").mkdir()
    empty = error(_scenario_with_checkpoint(tmp_path, tmp_path / "empty", "ddpg"))
    assert "not an agent checkpoint" in empty

    small = MarketEnv(horizon=5)
    flat = agents.make(
        "fixed_ratio",
        small.observation_space("platform_1"),
        type(small.action_space("platform_1"))(0, 1, (5,)),
    )
    flat.save(tmp_path / "five")
    shape = error(_scenario_with_checkpoint(tmp_path, tmp_path / "five", "fixed_ratio"))
    assert "made for actions of shape (5,), platform_1 has (37,)" in shape

    shutil.copytree(tmp_path / "ddpg", tmp_path / "broken")
    (tmp_path / "broken" / "networks.pt").write_bytes(b"")
    broken = error(_scenario_with_checkpoint(tmp_path, tmp_path / "broken", "ddpg"))
    assert str(tmp_path / "broken" / "networks.pt") in broken and "damaged" in broken


def test_a_tournament_entrant_from_a_damaged_checkpoint_is_a_one_line_error(
    tmp_path: Path,
) -> None:
    from marketsim.lab.tournament.config import Tournament, TournamentError

    agent, _ = _trained("ddpg")
    agent.save(tmp_path / "mine")
    (tmp_path / "mine" / "agent.json").write_text(
        (tmp_path / "mine" / "agent.json").read_text().replace('"seed": 2', '"seed": 3')
    )
    data = yaml.safe_load(
        """
        market: {horizon: 5}
        entrants:
          always: {agent: always_accept}
          mine: {agent: ddpg}
        seats: [platform_1]
        backgrounds: {low: {agent: fixed_ratio}}
        seeds: [0]
        """
    )
    data["entrants"]["mine"]["checkpoint"] = str(tmp_path / "mine")
    with pytest.raises(TournamentError) as caught:
        Tournament.from_dict(data)
    assert caught.value.field == "entrants.mine.checkpoint"
    assert str(tmp_path / "mine" / "agent.json") in str(caught.value)
    assert "\n" not in str(caught.value)


def test_no_unsafe_load_outside_the_trusted_path_for_old_checkpoints() -> None:
    """Every ``pickle.load``, ``torch.load`` and ``np.load`` of the project reads data only,
    except in the two functions that load old checkpoints when the caller trusts them
    (``agents.legacy``)."""
    import ast

    root = Path(__file__).resolve().parents[1]
    trusted = {("agents/legacy.py", "load_legacy_file"), ("agents/legacy.py", "load_legacy_dir")}
    found = []

    class Calls(ast.NodeVisitor):
        def __init__(self, path: Path) -> None:
            self.path, self.within = path, [""]

        def visit_FunctionDef(self, node: ast.FunctionDef) -> None:  # noqa: N802
            self.within.append(node.name)
            self.generic_visit(node)
            self.within.pop()

        def visit_Call(self, node: ast.Call) -> None:  # noqa: N802
            if isinstance(node.func, ast.Attribute):
                call = f"{getattr(node.func.value, 'id', '')}.{node.func.attr}"
                words = {k.arg: getattr(k.value, "value", None) for k in node.keywords}
                unsafe = (
                    call in ("pickle.load", "pickle.loads")
                    or (call == "torch.load" and words.get("weights_only") is not True)
                    or (call == "np.load" and words.get("allow_pickle") is not False)
                )
                where = self.path.relative_to(root)
                if unsafe and (where.as_posix(), self.within[-1]) not in trusted:
                    found.append(f"{where}:{node.lineno} {call} in {self.within[-1]}")
            self.generic_visit(node)

    for path in [*root.glob("marketsim/**/*.py"), *root.glob("agents/**/*.py")]:
        Calls(path).visit(ast.parse(path.read_text(encoding="utf-8")))
    assert found == []
