"""The run folder's report, its figures, and the runner's files behind them."""

from __future__ import annotations

import csv
import math
import re
from pathlib import Path

import numpy as np
import pytest
from matplotlib.collections import PolyCollection

from marketsim import plots
from marketsim.core.grid import HexGrid
from marketsim.files import csv_cells, read_table
from marketsim.lab.daystats import DayStats
from marketsim.lab.evaluation import EVALUATION_COLUMNS
from marketsim.lab.reports.run import write_report
from marketsim.lab.rundir import (
    DAY_COLUMNS,
    METRIC_COLUMNS,
    MetricsWriter,
    platform_metrics,
    read_metrics,
    read_traces,
)
from marketsim.lab.runner import RunDirError, check_run_dir
from marketsim.lab.runs import run_scenario
from marketsim.lab.scenario import Scenario, make_env
from marketsim.lab.tournament.matches import FOCAL_FAULT_COLUMNS, RESULT_COLUMNS

ROOT = Path(__file__).parents[1]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def scenario(focal_agent: dict, *, horizon: int = 8, seed: int = 0) -> Scenario:
    return Scenario.from_dict(
        {
            "name": "report_test",
            "seed": seed,
            "market": {"horizon": horizon},
            "platforms": {
                "platform_1": focal_agent,
                "default": {"agent": "fixed_ratio", "params": {"ratio": 0.3}},
            },
        }
    )


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("run") / "threshold"
    s = scenario({"agent": "threshold"})
    return run_scenario(s, episodes=2, out_dir=out, progress=False)


def test_every_figure_in_the_report_exists(run_dir: Path) -> None:
    report = (run_dir / "report.md").read_text()
    images = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", report)
    assert len(images) >= 4  # revenue, market over the day, action heatmap, action map
    for name in images:
        path = run_dir / name
        assert path.is_file(), name
        assert path.read_bytes()[:8] == PNG_MAGIC, name
    assert not list(run_dir.glob(".*tmp*")), "temporary files left behind"


def test_headline_table_puts_the_focal_platform_first(run_dir: Path) -> None:
    report = (run_dir / "report.md").read_text()
    table = [line for line in report.splitlines() if line.startswith("| ")]
    assert table[0].startswith("| platform | agent | mean daily revenue | ± std")
    assert table[1].startswith("| **platform_1** (focal) | `threshold`")
    assert [row.split("|")[1].strip() for row in table[2:]] == [
        f"platform_{k}" for k in range(2, 6)
    ]
    metrics = read_metrics(run_dir)
    mean = metrics.loc[metrics["platform"] == "platform_1", "revenue"].mean()
    assert f"**{mean:,.1f}**" in table[1]
    # The report's first section after the title is the summary and the headline.
    assert report.index("## Result") < report.index("![")


def test_traces_hold_the_documented_arrays(run_dir: Path) -> None:
    traces = read_traces(run_dir)
    assert traces is not None
    t, m, n = 8, 5, 37
    assert int(traces["episodes"]) == 2
    for name in ("online_drivers", "idle_drivers", "matched", "match_rate", "revenue"):
        assert traces[name].shape == (t, m), name
    assert traces["orders"].shape == (t, 3) and traces["served"].shape == (t, 3)
    assert traces["focal_action"].shape == (t, n)
    assert traces["focal_action_last"].shape == (t, n)
    assert np.allclose(traces["hours"], np.arange(t) * 0.25)
    assert list(traces["platforms"]) == [f"platform_{k}" for k in range(1, 6)]
    assert (traces["focal_action"] >= 0).all() and (traces["focal_action"] <= 1).all()
    # The mean over episodes agrees with the per-episode day totals of metrics.csv.
    metrics = read_metrics(run_dir)
    day_orders_1 = metrics.loc[metrics["platform"] == "platform_1", "orders_1"].mean()
    assert traces["orders"][:, 0].sum() == pytest.approx(day_orders_1, rel=1e-5)


def test_same_seed_same_orders_whatever_the_policy(run_dir: Path, tmp_path: Path) -> None:
    other = run_scenario(
        scenario({"agent": "always_accept"}),
        episodes=2,
        out_dir=tmp_path / "aa",
        progress=False,
        report=False,
    )
    a, b = (platform_metrics(read_metrics(d), "platform_1") for d in (run_dir, other))
    days = ["env_seed", "orders_1", "orders_2", "orders_3"]
    assert len(a) == 2
    assert a[days].to_numpy().tolist() == b[days].to_numpy().tolist()
    # And a rerun reproduces the run exactly.
    again = run_scenario(
        scenario({"agent": "threshold"}),
        episodes=2,
        out_dir=tmp_path / "again",
        progress=False,
        report=False,
    )
    assert (again / "metrics.csv").read_text() == (run_dir / "metrics.csv").read_text()


def test_report_of_a_run_without_episodes(tmp_path: Path) -> None:
    out = run_scenario(
        scenario({"agent": "always_accept"}), episodes=0, out_dir=tmp_path / "r", progress=False
    )
    assert "nothing to report" in (out / "report.md").read_text()
    with pytest.raises(FileNotFoundError):
        write_report(tmp_path)


def test_metrics_writer_widens_the_header_for_new_statistics(tmp_path: Path) -> None:
    path = tmp_path / "metrics.csv"
    writer = MetricsWriter(path, columns=("episode", "platform"))
    writer.append([{"episode": 0, "platform": "p", "critic_loss": float("nan")}])
    writer.append([{"episode": 1, "platform": "p", "critic_loss": 0.5, "q_actor": 2.0}])
    writer.append([{"episode": 2, "platform": "p"}])
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["episode", "platform", "critic_loss", "q_actor"]
    assert [r["critic_loss"] for r in rows] == ["", "0.5", ""]
    assert [r["q_actor"] for r in rows] == ["", "2", ""]


def test_check_run_dir(tmp_path: Path) -> None:
    check_run_dir(tmp_path / "new")  # a new folder
    (tmp_path / "notes.txt").write_text("x")
    check_run_dir(tmp_path)  # unrelated files do not block a run
    (tmp_path / "metrics.csv").write_text("episode\n")
    with pytest.raises(RunDirError, match="already holds a run"):
        check_run_dir(tmp_path)


def test_outputs_doc_names_every_metric_column() -> None:
    doc = (ROOT / "docs" / "outputs.md").read_text()
    missing = [c for c in METRIC_COLUMNS if f"`{c}`" not in doc]
    assert not missing, missing


def test_hex_map_draws_one_polygon_per_cell() -> None:
    grid = HexGrid.disk(radius=2)
    fig = plots.new_figure()
    ax = fig.add_subplot()
    values = np.linspace(0, 1, grid.n_cells)
    values[3] = np.nan
    collection = plots.hex_map(ax, grid, values, vmin=0, vmax=1, label="ratio")
    assert isinstance(collection, PolyCollection)
    assert len(collection.get_paths()) == grid.n_cells
    assert len(fig.axes) == 2  # the map and its colour bar
    with pytest.raises(ValueError, match="need 19 values"):
        plots.hex_map(ax, grid, values[:5])


def test_hex_map_inks_each_annotation_against_its_fill() -> None:
    """``shade`` reads the colour scale (viridis: light at the top); ``luminance`` the fill, so
    a diverging map's light middle gets black and its dark ends white."""
    grid = HexGrid.disk(radius=1)
    values = np.linspace(0.0, 1.0, grid.n_cells)  # 0 and 1 at the dark ends, 0.5 in the middle

    def inks(cmap: str, ink: str) -> list[str]:
        ax = plots.new_figure().add_subplot()
        plots.hex_map(ax, grid, values, cmap, 0.0, 1.0, annotate=True, fmt="{:.2f}", ink=ink)
        return [text.get_color() for text in ax.texts]

    middle = grid.n_cells // 2
    assert inks("viridis", "shade") == ["black" if v > 0.6 else "white" for v in values]
    diverging = inks("RdYlBu_r", "luminance")
    assert diverging[middle] == "black" and diverging[0] == diverging[-1] == "white"
    assert inks("RdYlBu_r", "shade")[middle] == "white"  # what luminance is for
    with pytest.raises(ValueError, match="ink must be"):
        plots.hex_map(plots.new_figure().add_subplot(), grid, values, ink="bold")


def test_render_rgb_is_an_image_of_the_requested_size() -> None:
    env = make_env(scenario({"agent": "always_accept"}))
    image = plots.render_rgb(env.grid, np.full(env.grid.n_cells, 0.3), size=(320, 240))
    assert image.shape == (240, 320, 3) and image.dtype == np.uint8
    assert image.std() > 0  # something was drawn


def test_the_report_says_the_profiles_own_interval_length(tmp_path: Path) -> None:
    """A profile of 30-minute intervals (``marketsim calibrate --interval 30`` makes such) is
    reported as one, not as the built-in profiles' 15 minutes."""
    from marketsim.core.profiles import save, synthetic_profile

    path = save(synthetic_profile(n_intervals=48), tmp_path / "half_hours.npz")
    s = Scenario.from_dict(
        {
            "name": "half_hours",
            "market": {"profile": str(path), "horizon": 4},
            "platforms": {"default": {"agent": "fixed_ratio", "params": {"ratio": 0.3}}},
        }
    )
    report = run_scenario(s, episodes=1, out_dir=tmp_path / "run", progress=False) / "report.md"
    text = report.read_text()
    assert "4 intervals of 30 minutes" in text and "per 30-minute interval" in text
    assert "15 minutes" not in text and "15-minute" not in text


def test_tables_read_back_exactly_with_one_rule_for_an_empty_cell(tmp_path: Path) -> None:
    """``files.read_table``: the floats ``csv_cells`` wrote come back bit for bit, an empty
    cell is NaN, True / False are booleans, a missing file is an empty frame."""
    rng = np.random.default_rng(3)
    values = rng.standard_normal(2_000) * 10.0 ** rng.integers(-6, 7, 2_000)
    rows = [
        {"k": k, "x": float(v), "flag": k % 2 == 0, "gap": math.nan if k % 3 else 0.5, "s": "a"}
        for k, v in enumerate(values)
    ]
    path = tmp_path / "t.csv"
    with open(path, "w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]), lineterminator="\n")
        writer.writeheader()
        writer.writerows(csv_cells(r) for r in rows)
    table = read_table(path)
    written = [float(format(v, ".12g")) for v in values]  # csv_cells keeps 12 digits
    assert table["x"].tolist() == written
    assert table["k"].dtype == np.int64 and table["flag"].dtype == bool
    assert table["gap"].isna().sum() == sum(1 for k in range(len(rows)) if k % 3)
    assert list(read_table(tmp_path / "none.csv", ("a", "b")).columns) == ["a", "b"]


def test_the_day_figures_are_named_once(run_dir: Path) -> None:
    """``DAY_COLUMNS`` is the one list of a day's figures: ``DayStats.day_rows`` makes exactly
    those, metrics.csv and evaluation.csv carry them, and results.csv prefixes them."""
    env = make_env(scenario({"agent": "threshold"}, horizon=3))
    log = DayStats(list(env.possible_agents), 3, len(env.grid.cells), "platform_1")
    env.reset(seed=1)
    for _ in range(3):
        actions = {p: np.ones(len(env.grid.cells), dtype=np.float32) for p in env.agents}
        _, rewards, _, _, infos = env.step(actions)
        log.add_step(actions, rewards, infos)
    assert all(list(row) == ["reward", *DAY_COLUMNS] for row in log.day_rows())
    assert set(DAY_COLUMNS) <= set(read_metrics(run_dir).columns)
    assert set(DAY_COLUMNS) <= set(EVALUATION_COLUMNS)
    figures = [c for c in RESULT_COLUMNS if c.startswith("focal_") and c not in FOCAL_FAULT_COLUMNS]
    focal = {c.removeprefix("focal_") for c in figures}
    assert focal <= set(DAY_COLUMNS)
