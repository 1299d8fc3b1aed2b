"""The parameters of ``ddpg`` (and, with the refiner's, ``pi_ddpg``): one model, each field
with its rule, default and description (``agents.make`` validates through it; the docs'
tables are generated from it). docs/training.md ("How the learner is built") explains the
choices beyond the paper."""

from __future__ import annotations

from typing import Any, ClassVar

from pydantic import Field

from agents.base import AgentParams
from marketsim.schema import Choice, Flag, Integer, Integers, Number

ACTOR_OUTPUTS = ("tanh", "linear")
ENCODERS = ("convlstm", "cell_features")


class DDPGParams(AgentParams):
    """``ddpg``'s parameters (and, with the refiner's, ``pi_ddpg``'s). Section 6.3 of the paper
    gives actor_lr, critic_lr, tau, batch_size and noise_sigma; the rest are choices of this
    implementation, explained in docs/training.md ("How the learner is built")."""

    # ``preset: paper``: the paper's learner in every choice made beyond it here: one critic
    # on the total reward, the market's observation as it is, no per-cell biases, rank-based
    # replay, sigma 0.1. The hyperparameters the scenario sets (gamma, schedules) still apply.
    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {
        "paper": {
            "per_cell_credit": False,
            "cell_bias": False,
            "action_echo": True,
            "actor_output": "tanh",
            "noise_sigma": 0.1,
            "per_alpha": 0.7,
        },
    }

    preset: Choice(("paper",), optional=True) = Field(
        None,
        description="`paper`: the paper's choices of `per_cell_credit`, `cell_bias`, "
        "`action_echo`, `actor_output` (and `refine_bound` for `pi_ddpg`) plus `noise_sigma: "
        "0.1` and `per_alpha: 0.7`, whatever the defaults become; parameters given beside it "
        "win. `config.yaml` shows the values it resolved to",
    )
    actor_lr: Number(0, low_open=True) = Field(1e-4, description="Adam step of the actor (6.3)")
    critic_lr: Number(0, low_open=True) = Field(3e-4, description="Adam step of the critic (6.3)")
    gamma: Number(0, 1) = Field(0.99, description="discount factor")
    tau: Number(0, 1, low_open=True) = Field(0.005, description="soft target update rate (6.3)")
    batch_size: Integer(1) = Field(
        128, description="minibatch size N; batches hold min(N, |R|) transitions (6.3)"
    )
    buffer_size: Integer(1) = Field(
        50_000, description="replay capacity in transitions (~2.6 kB each on the market)"
    )
    learning_starts: Integer(1) = Field(
        128, description="updates begin once the buffer holds this many transitions"
    )
    noise_sigma: Number(0) = Field(
        0.1, description="initial exploration sigma on the [0, 1] action (6.3)"
    )
    noise_decay_episodes: Integer(1) = Field(
        1000, description="episodes over which sigma declines linearly to zero"
    )
    per_alpha: Number(0) = Field(0.7, description="priority exponent of rank-based replay")
    per_beta0: Number(0, 1) = Field(
        0.5, description="initial importance-sampling exponent, annealed to 1"
    )
    per_beta_steps: Integer(0) = Field(
        96_000, description="updates over which beta reaches 1 (1,000 days of 96)"
    )
    history_length: Integer(1, 255) = Field(
        4, description="L, observations of the day the encoder reads (current included)"
    )
    encoder: Choice(ENCODERS) = Field(
        "convlstm",
        description="grid networks' encoder: `convlstm`, the paper's hex ConvLSTM on the last "
        "L observations; `cell_features`, `cell_bandit`'s per-cell features of the newest "
        "observation through one learned layer (a study of the encoder, docs/training.md)",
    )
    hidden_channels: Integer(1) = Field(
        12, description="ConvLSTM and head channels of the grid networks"
    )
    hidden_sizes: Integers(1) = Field(
        [256, 256], description="MLP widths for flat observations; the first is the encoder's"
    )
    reward_scale: Number(0, low_open=True) = Field(
        0.01, description="rewards are multiplied by this before learning"
    )
    shared_encoder: Flag() = Field(
        True, description="the actor reads the critic's encoding instead of its own"
    )
    per_cell_credit: Flag() = Field(
        False,
        description="train each cell's value of the grid critic on that cell's own fares "
        '(`infos[p]["revenue_by_cell"]`)',
    )
    cell_bias: Flag() = Field(
        False,
        description="a bias per cell in the actor's output and the critic's first layer, so a "
        "cell's place in the city can shape its policy",
    )
    action_echo: Flag() = Field(
        True,
        description="`false`: the learner does not read its own previous action (the "
        "`last_action` channel zeroed; `idle_on` holds all idle drivers, `idle_off` none)",
    )
    actor_output: Choice(ACTOR_OUTPUTS) = Field(
        "tanh",
        description="`tanh`: the paper's output onto [0, 1], which saturates where the best "
        "ratio is 1; `linear`: 0.5 pre + 0.5 clipped to [0, 1], trained with inverted "
        "gradients (Hausknecht and Stone 2016), so a ratio near a bound can still move",
    )
