"""``sb3``: a Stable-Baselines3 model in a platform's seat.

A model trained with any single-agent library on ``marketsim.SingleAgentMarketEnv`` sees the
platform's ``MarketEnv`` observation and plays its action, so it can take the platform's seat
as it is. In a scenario or a tournament::

    platform_1: {agent: sb3, checkpoint: model.zip, params: {algo: SAC}, trusted: true}

``checkpoint`` is the zip SB3's ``model.save`` writes; ``algo`` the class that loads it (an
algorithm with a continuous action space that ``stable_baselines3`` exports). ``act(obs)`` is
``model.predict(obs, deterministic=...)``, clipped to the action space, as float32.

Trust: SB3's zip holds pickled (cloudpickle) objects, which can run any code while they load.
A model is therefore loaded only when the caller trusts its source: ``trusted: true`` on the
spec (``agents.make("sb3", ..., checkpoint=path, trusted=True)``), or
``MARKETSIM_TRUST_CHECKPOINTS=1`` (``--trust-checkpoints``), as for marketsim's old pickle
checkpoints (``agents.checkpoint``). An untrusted model is refused before SB3 is imported.

Saving (``Agent.save``): the agent writes marketsim's checkpoint folder with the zip's bytes
in its state (``arrays.npz``), so a run's checkpoints hold the model it played and a resume is
exact even if the original file changes. Such a folder holds a pickle again, so
``agents.load`` of it needs the same trust.

SB3 imports torch, so ``stable_baselines3`` is imported only when an ``sb3`` agent is built;
it is the ``sb3`` extra (``pip install 'marketsim[sb3]'``).
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from pydantic import Field

from agents import checkpoint
from agents.base import (
    Agent,
    AgentParams,
    ObservationLayout,
    ParamsError,
    register,
    validate_params,
)
from marketsim.schema import Choice, Flag

# SB3's algorithms for a continuous (Box) action space, as ``stable_baselines3`` exports them.
ALGOS = ("A2C", "DDPG", "PPO", "SAC", "TD3")
INSTALL = "pip install 'marketsim[sb3]'"


class SB3Params(AgentParams):
    """``sb3``'s parameters."""

    algo: Choice(ALGOS) = Field(
        "SAC", description="the Stable-Baselines3 class that wrote the model zip (`checkpoint`)"
    )
    deterministic: Flag() = Field(
        True,
        description="`predict(obs, deterministic=...)`: the policy's mean action; `false` "
        "samples, from the agent's own torch generator (seeded by the agent's seed)",
    )


@register("sb3")
class SB3Agent(Agent):
    """A Stable-Baselines3 model as a marketsim policy. It does not learn in marketsim.

    Args:
        observation_space: the platform's observation space; the model's must have its shape.
        action_space: the platform's action space (a Box); the model's must have its shape.
        seed: seeds the torch generator of a stochastic predict (``deterministic: false``).
        layout: unused (the model sees the observation as it was trained on it).
        checkpoint: the model zip (``model.save``); or give ``model``.
        model: an SB3 model in memory (no trust needed: it is loaded already).
        trusted: whether ``checkpoint`` may be unpickled; None: ``MARKETSIM_TRUST_CHECKPOINTS``.
        **params: ``SB3Params``.

    Raises:
        agents.ParamsError: neither or both of ``checkpoint`` and ``model``; SB3 not installed.
        agents.checkpoint.CheckpointError: the zip is not trusted, missing, not a model of
            ``algo``, or made for other shapes (one line naming the file).
    """

    Params = SB3Params
    own_checkpoint: ClassVar[bool] = True

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        seed: int | None = None,
        layout: ObservationLayout | None = None,
        *,
        checkpoint: str | Path | None = None,
        model: Any = None,
        trusted: bool | None = None,
        **params: Any,
    ) -> None:
        super().__init__(observation_space, action_space, seed, layout, **params)
        if checkpoint is None and model is None:
            raise ParamsError(
                self.kind, "", "needs `checkpoint`: the model zip (SB3's model.save), or model="
            )
        if checkpoint is not None and model is not None:
            raise ParamsError(self.kind, "", "give `checkpoint` or model=, not both")
        self._zip: bytes | None = None  # the bytes the model was loaded from, for save
        if checkpoint is not None:
            path = Path(checkpoint)
            _check_trusted(path, trusted)
            try:
                self._zip = path.read_bytes()
            except OSError as err:
                raise checkpoint_error(path, f"not readable ({err.strerror})") from None
            model = load_model(self.config.algo, self._zip, path)
        self.model = model
        self._check_spaces(checkpoint)
        self._rng: Any = None  # the torch generator state of a stochastic predict
        if not self.config.deterministic:
            import torch  # the model is loaded: torch is imported already

            generator = torch.Generator()
            if seed is None:
                generator.seed()
            else:
                generator.manual_seed(seed)
            self._rng = generator.get_state()

    def _check_spaces(self, source: str | Path | None) -> None:
        where = Path(source) if source is not None else "the model"
        for what, theirs, mine in (
            ("observation", self.model.observation_space, self.observation_space),
            ("action", self.model.action_space, self.action_space),
        ):
            shape = getattr(theirs, "shape", None)
            if what == "action" and not isinstance(theirs, spaces.Box):
                raise checkpoint_error(
                    where, f"a model of a {type(theirs).__name__} action space, not a Box"
                )
            if shape is None or tuple(shape) != tuple(mine.shape):
                raise checkpoint_error(
                    where,
                    f"made for {what}s of shape {shape}, the platform has {tuple(mine.shape)}",
                )

    def act(self, obs: np.ndarray, explore: bool = False) -> np.ndarray:
        """``model.predict(obs)`` clipped to the action space, as float32; ``explore`` (a
        learner's training flag) samples as ``deterministic: false`` does."""
        deterministic = self.config.deterministic and not explore
        if deterministic:
            action, _ = self.model.predict(obs, deterministic=True)
        else:
            action = self._sample(obs)
        action = np.asarray(action, dtype=np.float32).reshape(self.action_space.shape)
        return np.clip(action, self.action_space.low, self.action_space.high)

    def _sample(self, obs: np.ndarray) -> np.ndarray:
        """A stochastic predict drawn from this agent's own generator: SB3 samples from
        torch's global one, so it is swapped in for the call and its state kept."""
        import torch  # loaded with the model

        if self._rng is None:  # deterministic: true, explore=True: seeded as the agent
            self._rng = torch.Generator().manual_seed(self.seed or 0).get_state()
        with torch.random.fork_rng(devices=[]):
            torch.set_rng_state(self._rng)
            action, _ = self.model.predict(obs, deterministic=False)
            self._rng = torch.get_rng_state()
        return action

    def model_zip(self) -> bytes:
        """The model as SB3's zip: the bytes it was loaded from, or a model in memory saved."""
        if self._zip is None:
            buffer = io.BytesIO()
            self.model.save(buffer)
            self._zip = buffer.getvalue()
        return self._zip

    def checkpoint_state(self) -> dict[str, Any]:
        """The model zip's bytes (and a stochastic predict's generator state)."""
        state: dict[str, Any] = {"model_zip": np.frombuffer(self.model_zip(), dtype=np.uint8)}
        if self._rng is not None:
            state["torch_rng"] = self._rng.numpy().copy()
        return state

    @classmethod
    def from_checkpoint(cls, saved: checkpoint.Saved, *, trusted: bool | None = None) -> Agent:
        """The agent of a checkpoint folder ``save`` wrote; its model zip is a pickle, so it
        loads only if trusted (``trusted``, or ``MARKETSIM_TRUST_CHECKPOINTS``)."""
        _check_trusted(saved.path, trusted)
        c = saved.config
        layout = None if c["layout"] is None else ObservationLayout(**c["layout"])
        algo = validate_params(cls.kind, cls.Params, c["params"]).algo
        blob = np.asarray(saved.state["model_zip"], dtype=np.uint8).tobytes()
        agent = cls(
            c["observation_space"],
            c["action_space"],
            seed=c["seed"],
            layout=layout,
            model=load_model(algo, blob, saved.path),
            **c["params"],
        )
        agent._zip = blob
        if "torch_rng" in saved.state:
            import torch  # loaded with the model

            agent._rng = torch.from_numpy(np.asarray(saved.state["torch_rng"], dtype=np.uint8))
        return agent


def load_model(algo: str, blob: bytes, source: Path) -> Any:
    """The SB3 model of class ``algo`` in the zip ``blob`` (read from ``source``), on the CPU.
    The caller has checked that ``source`` is trusted: this unpickles.

    Raises:
        agents.ParamsError: Stable-Baselines3 is not installed.
        agents.checkpoint.CheckpointError: not a model ``algo`` loads.
    """
    try:
        import stable_baselines3  # imports torch: only when an sb3 agent is built
    except ImportError:
        raise ParamsError(
            "sb3", "", f"needs Stable-Baselines3, which is not installed: {INSTALL}"
        ) from None
    cls = getattr(stable_baselines3, algo)
    try:
        return cls.load(io.BytesIO(blob), device="cpu")
    except Exception as err:  # noqa: BLE001 (SB3's loader raises many kinds)
        raise checkpoint_error(
            source, f"not a Stable-Baselines3 {algo} model ({_first_line(err)})"
        ) from None


def _check_trusted(path: Path, trusted: bool | None) -> None:
    if not (checkpoint.trusted_by_default() if trusted is None else trusted):
        raise checkpoint_error(
            path,
            "a Stable-Baselines3 model, whose zip can run code when loaded (pickle); load it "
            "only if you trust its source: `trusted: true` on the agent's spec, or "
            "--trust-checkpoints",
        )


def checkpoint_error(path: Path | str, problem: str) -> checkpoint.CheckpointError:
    """The one-line error of a model file."""
    return checkpoint.CheckpointError(f"{path}: {problem}")


def _first_line(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return text[0] if text else type(err).__name__
