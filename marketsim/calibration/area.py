"""The calibrated area: which H3 cells a city's logs are binned into (``docs/calibration.md``,
"Area")."""

from __future__ import annotations

import heapq
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h3
import numpy as np

from marketsim.calibration.logs import (
    CalibrationError,
)
from marketsim.calibration.options import MAX_AUTO_CELLS, CalibrationOptions
from marketsim.core.grid import HexGrid


@dataclass(frozen=True)
class Area:
    """The cells kept. Attributes: cells (H3 ids), center (ring 0, or None: the most central
    cell), resolution, method (``disk``, ``auto`` or ``file``), detail (for the summary)."""

    cells: tuple[str, ...]
    center: str | None
    resolution: int
    method: str
    detail: dict[str, Any] = field(default_factory=dict)


def select_area(options: CalibrationOptions, order_origins: np.ndarray, resolution: int) -> Area:
    """The area of ``options``; ``order_origins`` (H3 integers) feed ``auto``."""
    if options.center is not None:
        lat, lng = options.center
        center = h3.latlng_to_cell(lat, lng, resolution)
        cells = tuple(h3.grid_disk(center, int(options.radius or 0)))
        return Area(cells, center, resolution, "disk", {"radius": options.radius})
    if options.cells_file is not None:
        cells = read_cells_file(options.cells_file)
        return Area(cells, None, resolution, "file", {"file": str(options.cells_file)})
    return auto_area(order_origins, options.coverage, resolution)


def read_cells_file(path: str | Path) -> tuple[str, ...]:
    """H3 cells listed one per line (blank lines and ``#`` comments ignored), deduplicated."""
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError as err:
        raise CalibrationError(f"{path}: cannot read the cells file ({err.strerror})") from None
    cells: dict[str, None] = {}
    for number, line in enumerate(lines, start=1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        if not h3.is_valid_cell(text):
            raise CalibrationError(f"{path} line {number}: {text!r} is not an H3 cell")
        cells[text] = None
    if not cells:
        raise CalibrationError(f"{path}: no H3 cell listed")
    resolutions = {h3.get_resolution(c) for c in cells}
    if len(resolutions) > 1:
        raise CalibrationError(f"{path}: cells of several resolutions {sorted(resolutions)}")
    return tuple(cells)


def auto_area(origins: np.ndarray, coverage: float, resolution: int) -> Area:
    """The connected set grown greedily from the densest cell until it covers ``coverage`` of
    ``origins`` (H3 integers), holes filled.

    At each step the cell adjacent to the set that holds the most origins joins (ties: the
    smaller H3 id). When no adjacent cell holds any, the shortest grid path to the nearest cell
    that does joins, so the set stays connected.
    """
    if origins.size == 0:
        raise CalibrationError("no valid order to choose the area from (--cells auto)")
    ids, counts = np.unique(origins, return_counts=True)
    count = {h3.int_to_str(int(c)): int(n) for c, n in zip(ids, counts, strict=True)}
    target = coverage * float(counts.sum())
    start = min(count, key=lambda c: (-count[c], c))
    area: set[str] = set()
    covered = 0
    heap: list[tuple[int, str]] = []
    pushed = {start}
    bridged = 0

    def join(cell: str) -> None:
        nonlocal covered
        area.add(cell)
        covered += count.get(cell, 0)
        for nb in h3.grid_disk(cell, 1):
            if nb not in pushed:
                pushed.add(nb)
                heapq.heappush(heap, (-count.get(nb, 0), nb))

    join(start)
    while covered < target - 1e-9:
        if len(area) > MAX_AUTO_CELLS:
            raise CalibrationError(
                f"--cells auto needs more than {MAX_AUTO_CELLS} cells to cover "
                f"{coverage:.0%} of the order origins; lower --coverage or give --center/--radius"
            )
        while heap and heap[0][1] in area:
            heapq.heappop(heap)
        if heap and heap[0][0] < 0:
            join(heapq.heappop(heap)[1])
            continue
        path = _bridge(area, count)
        for cell in path:
            if cell not in area:
                join(cell)
                bridged += 1
    holes = _holes(area)
    area |= holes
    share = sum(count.get(c, 0) for c in area) / float(counts.sum())
    detail = {
        "coverage_target": coverage,
        "densest_cell": start,
        "bridge_cells": bridged,
        "holes_filled": len(holes),
        "origins_covered": round(share, 6),
    }
    return Area(tuple(sorted(area)), None, resolution, "auto", detail)


def _bridge(area: set[str], count: dict[str, int]) -> list[str]:
    """The grid path from the area to the nearest cell holding data (rare: data in islands)."""
    boundary = [c for c in area if any(nb not in area for nb in h3.grid_disk(c, 1))]
    best: tuple[int, int, str, str] | None = None
    for cell, n in count.items():
        if n == 0 or cell in area:
            continue
        for a in boundary:
            try:
                d = h3.grid_distance(a, cell)
            except h3.H3BaseException:  # too far apart for H3's local coordinates
                continue
            key = (d, -n, cell, a)
            if best is None or key < best:
                best = key
    if best is None:
        raise CalibrationError(
            "--cells auto cannot connect the order origins into one area; give --center/--radius"
        )
    return list(h3.grid_path_cells(best[3], best[2]))


def _holes(area: set[str]) -> set[str]:
    """Cells enclosed by ``area`` (not reachable from outside without crossing it)."""
    center = min(area)
    try:
        radius = max(h3.grid_distance(center, c) for c in area) + 1
    except h3.H3BaseException:  # an area across an icosahedron's distortions: leave it as is
        return set()
    disk = set(h3.grid_disk(center, radius))
    outside = disk - area
    rim = outside - set(h3.grid_disk(center, radius - 1))
    reached = set(rim)
    stack = list(rim)
    while stack:
        for nb in h3.grid_disk(stack.pop(), 1):
            if nb in outside and nb not in reached:
                reached.add(nb)
                stack.append(nb)
    return outside - reached


def cell_index(grid: HexGrid, cells: np.ndarray) -> np.ndarray:
    """Action-order index of each H3 integer in ``cells``; -1 outside the grid."""
    ids = np.array([h3.str_to_int(c) for c in grid.cells], dtype=np.int64)
    sorter = np.argsort(ids)
    ordered = ids[sorter]
    pos = np.minimum(np.searchsorted(ordered, cells), len(ordered) - 1)
    return np.where(ordered[pos] == cells, sorter[pos], -1)
