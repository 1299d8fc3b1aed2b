"""Loading the pickle-based checkpoints of format 2 and before, for trusted files only.

Such a checkpoint is a folder (``kind.txt``, ``config.pkl``, ``state.pkl`` and a learner's
``networks.pt``) or, for a rule agent, one pickle file holding ``{"kind", "agent"}``. Pickles
can run any code while they load, so ``agents.load`` calls these only when the caller trusts
the source (``agents.load(path, trusted=True)`` or ``--trust-checkpoints``;
``agents.checkpoint``). They hold a learner's state as its ``state_dict`` did, which
``load_state_dict`` still reads. Saving the agent again writes the safe format.
"""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

from agents import checkpoint


def load_legacy_dir(cls: type, path: str | Path) -> Any:
    """An agent of class ``cls`` (a learner, with ``load_state_dict``) from an old folder."""
    import torch  # only learners wrote folders; rule agents load without torch

    path = Path(path)
    if not hasattr(cls, "load_state_dict"):
        raise checkpoint.CheckpointError(f"{path}: not an agent checkpoint")
    with open(path / "config.pkl", "rb") as fh:
        config = pickle.load(fh)  # noqa: S301 (trusted by the caller)
    agent = cls(
        config["observation_space"],
        config["action_space"],
        seed=config["seed"],
        layout=config["layout"],
        **config["params"],
    )
    with open(path / "state.pkl", "rb") as fh:
        state = pickle.load(fh)  # noqa: S301 (trusted by the caller)
    state["networks"] = torch.load(path / checkpoint.TENSORS_FILE, weights_only=True)
    agent.load_state_dict(state)
    return agent


def load_legacy_file(path: str | Path) -> Any:
    """A rule agent pickled whole into one file."""
    with open(path, "rb") as fh:
        blob = pickle.load(fh)  # noqa: S301 (the caller trusts this file: see agents.load)
    if not isinstance(blob, dict) or "agent" not in blob:
        raise checkpoint.CheckpointError(f"{path}: not an agent checkpoint")
    return blob["agent"]
