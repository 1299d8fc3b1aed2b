"""The experiment's figures: one PNG each from a synthetic ``results`` frame."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from marketsim.core.grid import HexGrid
from marketsim.lab.experiment import bands, figures

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
VARIANTS = ["pi_ddpg", "ddpg", "always_accept"]
GRID = HexGrid.disk(radius=1)


def results_frame(n_seeds: int, n_episodes: int, *, seed: int = 0) -> pd.DataFrame:
    """Three variants on the same (seed, episode) days: pi_ddpg refines, ddpg does not,
    always_accept has no learner (no always_accept_revenue, no gain)."""
    rng = np.random.default_rng(seed)
    seeds = np.arange(n_seeds) + 10
    episode, seed_col = np.meshgrid(np.arange(n_episodes), seeds, indexing="ij")
    days = pd.DataFrame({"seed": seed_col.ravel(), "episode": episode.ravel()})
    reference = 1000.0 + rng.normal(0.0, 50.0, len(days))  # the day's always-accept revenue
    frames = []
    for k, variant in enumerate(VARIANTS):
        learner = variant != "always_accept"
        revenue = reference * (1.0 + 0.01 * k + rng.normal(0.0, 0.02, len(days)))
        frame = days.assign(
            variant=variant,
            revenue=revenue,
            always_accept_revenue=reference if learner else np.nan,
            gain_pct=100.0 * (revenue / reference - 1.0) if learner else np.nan,
            revenue_standard=0.7 * revenue,
            revenue_discount=0.3 * revenue,
            matched_1=rng.integers(0, 50, len(days)),
            matched_2=rng.integers(0, 50, len(days)),
            matched_3=rng.integers(0, 50, len(days)),
            match_rate=rng.uniform(0.0, 1.0, len(days)),
            q_actor=rng.normal(0.0, 1.0, len(days)) if learner else np.nan,
            q_refined=rng.normal(0.5, 1.0, len(days)) if variant == "pi_ddpg" else np.nan,
        )
        frames.append(frame)
    results = pd.concat(frames, ignore_index=True)
    some = (results["episode"] + results["seed"]) % 4 == 1  # none when there is one episode
    results.loc[some, "revenue"] = np.nan
    # ddpg lacks the last two episodes of its first seed
    gone = (
        (results["variant"] == "ddpg")
        & (results["seed"] == seeds[0])
        & (results["episode"] >= n_episodes - 2)
    )
    if n_episodes > 2:
        results = results[~gone].reset_index(drop=True)
    return results


# Drawing is cheap, rendering a PNG is not: the figures are drawn for every shape below, and
# written (rendered) once per function in test_every_figure_writes_a_png.
@pytest.fixture(
    scope="module",
    params=[(1, 1), (3, 1), (1, 5), (3, 120)],
    ids=["1seed-1ep", "3seeds-1ep", "1seed-5ep", "3seeds-120ep"],
)
def results(request: pytest.FixtureRequest) -> pd.DataFrame:
    return results_frame(*request.param)


def refiner_gains() -> pd.DataFrame:
    """A ``refiner_gain.csv`` frame: two checkpoints, K in {2, 4}, three decisions each."""
    rng = np.random.default_rng(4)
    keys = [(e, k) for e in (2, 3) for k in (2, 4) for _ in range(3)]
    return pd.DataFrame({"episode": [e for e, _ in keys], "steps": [k for _, k in keys]}).assign(
        gain=rng.normal(0.01, 0.02, len(keys))
    )


def is_png(path: Path) -> bool:
    return path.is_file() and path.read_bytes()[:8] == PNG_MAGIC


def n_axes(fig) -> int:
    """Visible axes, colour bars excluded."""
    return sum(1 for ax in fig.axes if ax.get_visible() and ax.get_label() != "<colorbar>")


def test_seed_table_is_episode_by_seed_over_the_days_present() -> None:
    res = results_frame(3, 5)
    table = bands.seed_table(res, "ddpg", "revenue_standard")
    assert list(table.index) == [0, 1, 2, 3, 4]
    assert list(table.columns) == [10, 11, 12]
    assert table.loc[3:, 10].isna().all() and table.loc[:2, 10].notna().all()
    assert bands.seed_table(res, "nobody", "revenue").empty
    assert bands.seed_table(res, "ddpg", "no_such_column").isna().all().all()


def test_improvement_over_itself_is_zero_and_ratio_is_per_day() -> None:
    res = results_frame(3, 120)
    same = bands.paired_improvement(res, "ddpg", "ddpg")
    assert same.shape == (120, 3)
    finite = same.to_numpy()[np.isfinite(same.to_numpy())]
    assert finite.size > 0 and np.all(finite == 0.0)
    # NaN exactly where a revenue is NaN or the episode is missing
    revenue = bands.seed_table(res, "ddpg", "revenue")
    assert (same.isna() == revenue.isna()).all().all()

    gain = bands.paired_improvement(res, "pi_ddpg", "ddpg")
    a = bands.seed_table(res, "pi_ddpg", "revenue")
    b = bands.seed_table(res, "ddpg", "revenue")
    np.testing.assert_allclose(gain.loc[4, 11], 100.0 * (a.loc[4, 11] / b.loc[4, 11] - 1.0))
    assert bands.paired_improvement(res, "pi_ddpg", "nobody").empty


def test_band_quantiles_match_numpy() -> None:
    rng = np.random.default_rng(3)
    for seeds in (1, 2, 3, 8):
        values = rng.normal(size=(40, seeds))
        values[rng.uniform(size=values.shape) < 0.3] = np.nan
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # numpy warns on an all-NaN row
            expected = np.nanpercentile(values, [25, 75], axis=1)
        got = bands.row_quantiles(values, (0.25, 0.75))
        np.testing.assert_allclose(got, expected, equal_nan=True)


def test_episode_blocks_split_evenly() -> None:
    assert figures.episode_blocks(1000, 5) == [
        (0, 199),
        (200, 399),
        (400, 599),
        (600, 799),
        (800, 999),
    ]
    assert figures.episode_blocks(3, 5) == [(0, 0), (1, 1), (2, 2)]
    assert figures.episode_blocks(7, 3) == [(0, 2), (3, 4), (5, 6)]
    assert figures.episode_blocks(0, 5) == []


def test_curves_and_gain(results: pd.DataFrame) -> None:
    fig = figures.draw_curves(results, VARIANTS)
    assert n_axes(fig) == 1
    labels = fig.axes[0].get_legend_handles_labels()[1]
    assert labels == [*VARIANTS, "always-accept in the seat, same days"]
    rate = figures.draw_curves(results, VARIANTS, column="match_rate", ylabel="rate", title="t")
    assert rate.axes[0].get_ylabel() == "rate"
    assert rate.axes[0].get_legend_handles_labels()[1] == VARIANTS  # no always-accept line
    no_reference = figures.draw_curves(results.assign(always_accept_revenue=np.nan), VARIANTS)
    assert no_reference.axes[0].get_legend_handles_labels()[1] == VARIANTS

    gain = figures.draw_gain(results, VARIANTS)
    assert n_axes(gain) == 1
    assert gain.axes[0].get_legend_handles_labels()[1] == ["pi_ddpg", "ddpg"]  # no learner: out


def test_improvement_figure(results: pd.DataFrame, tmp_path: Path) -> None:
    pairs = [("pi_ddpg", "ddpg"), ("ddpg", "always_accept"), ("ddpg", "nobody")]
    fig = figures.draw_improvement(results, pairs)
    assert n_axes(fig) == 3
    assert fig.axes[0].get_title().startswith("pi_ddpg over ddpg")
    with pytest.raises(ValueError, match="no pairs"):
        figures.write("improvement", tmp_path, {"results": results, "pairs": []})


def test_operations_figure(results: pd.DataFrame) -> None:
    fig = figures.draw_operations(results, VARIANTS)
    assert n_axes(fig) == 6
    assert fig.axes[-1].get_ylim() == (0.0, 1.02)
    if results["episode"].nunique() == 1:  # whole episodes on the axis, not fractions
        assert all(list(ax.get_xticks()) == [1] for ax in fig.axes)


def test_q_gain_figure(results: pd.DataFrame, tmp_path: Path) -> None:
    fig = figures.draw_q_gain(results, VARIANTS)
    assert fig is not None
    assert fig.axes[0].get_legend_handles_labels()[1] == ["pi_ddpg"]

    no_refiner = results.assign(q_refined=np.nan)
    assert figures.write("q_gain", tmp_path, {"results": no_refiner, "variants": VARIANTS}) is False
    absent = results.drop(columns=["q_actor", "q_refined"])
    assert figures.write("q_gain", tmp_path, {"results": absent, "variants": VARIANTS}) is False
    assert not list(tmp_path.iterdir())


def test_every_figure_writes_a_png(tmp_path: Path) -> None:
    long, one = results_frame(3, 120), results_frame(3, 1)  # smoothing; a band of one episode
    data = {"results": long, "variants": VARIANTS, "pairs": [("pi_ddpg", "ddpg")]}
    data["actions"] = {"pi_ddpg": np.random.default_rng(2).uniform(0.0, 1.0, (1, 8, GRID.n_cells))}
    data |= {"grid": GRID, "minutes": 15.0, "gains": refiner_gains()}
    for name in figures.FIGURES:
        assert figures.write(name, tmp_path, data) is True
    (tmp_path / "one").mkdir()
    assert figures.write("gain", tmp_path / "one", {"results": one, "variants": VARIANTS})
    written = sorted(p.name for p in tmp_path.iterdir() if p.is_file())
    assert written == sorted(kind.file for kind in figures.FIGURES.values())
    assert is_png(tmp_path / "one" / "gain.png")
    assert all(is_png(tmp_path / name) for name in written)


@pytest.mark.parametrize("n_episodes", [1, 12])
def test_policy_figure(n_episodes: int) -> None:
    rng = np.random.default_rng(1)
    steps = 8
    actions = {
        "pi_ddpg": rng.uniform(0.0, 1.0, (n_episodes, steps, GRID.n_cells)),
        "ddpg": rng.uniform(0.0, 1.0, (max(1, n_episodes - 1), steps, GRID.n_cells)),
    }
    actions["ddpg"][0, 0, 0] = np.nan
    blocks = figures.episode_blocks(n_episodes, 5)
    fig = figures.draw_policy(actions, GRID, 15.0, blocks=5)
    ddpg_blocks = len(figures.episode_blocks(actions["ddpg"].shape[0], 5))
    assert n_axes(fig) == (1 + len(blocks)) + (1 + ddpg_blocks)
    assert sum(ax.get_label() == "<colorbar>" for ax in fig.axes) == 1
    titles = [ax.get_title() for ax in fig.axes if ax.get_visible()]
    assert titles[0] == "pi_ddpg: episode 1"
    if n_episodes == 12:
        assert titles[1:6] == [
            "episodes 1-3",
            "episodes 4-6",
            "episodes 7-8",
            "episodes 9-10",
            "episodes 11-12",
        ]


def test_policy_figure_rejects_bad_shapes(tmp_path: Path) -> None:
    grid = {"grid": GRID, "minutes": 15.0}
    with pytest.raises(ValueError, match="must be"):
        figures.write("policy", tmp_path, {"actions": {"a": np.zeros((2, 8, 3))}} | grid)
    with pytest.raises(ValueError, match="no variant"):
        figures.write("policy", tmp_path, {"actions": {"a": np.zeros((0, 8, 7))}} | grid)
    assert not list(tmp_path.iterdir())
