"""Market profiles: the calibrated inputs of the simulator (SPEC sections 3 and 6).

A profile holds, for one city and day type:

- ``cells``: the H3 cells (their grid is ``profile.grid``);
- ``demand``: mean order arrivals per interval, cell and type, shape (T, n_cells, 3);
- ``od``: origin-destination distribution, (n_cells, n_cells) or (T, n_cells, n_cells), rows
  summing to 1;
- ``supply``: mean online drivers per platform and interval, shape (n_platforms, T);
- ``fares`` and ``trip_per_distance`` (intervals of driving per unit of grid distance).

Profiles are stored as versioned ``.npz`` files (``save``/``load``). The built-in ``beijing``
profile is synthetic: the paper's data is private, so ``tools/make_beijing_profile.py`` generates
it with ``synthetic_profile`` from a fixed seed, with parameters chosen so that the market shows
the paper's stylised facts (``docs/model.md``).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources
from pathlib import Path

import h3
import numpy as np

from marketsim.core.fares import Fares
from marketsim.core.grid import DEFAULT_CENTER, DEFAULT_RESOLUTION, HexGrid

PROFILE_FORMAT = "marketsim-profile"
PROFILE_VERSION = 1
N_TYPES = 3  # 1 = Discount Express only, 2 = Standard Express only, 3 = either
BUILTIN = ("beijing", "beijing_sparse")


class ProfileError(ValueError):
    """A profile file or array that cannot be used."""


@dataclass(frozen=True, eq=False)
class Profile:
    """The inputs of one market. Arrays are read-only after construction.

    Attributes:
        name: short name (used in reports).
        cells: H3 cell ids (any order; ``grid.cells`` is the action order and the arrays are
            stored in that order).
        demand: (T, n_cells, 3) mean arrivals per interval, cell and order type.
        od: (n_cells, n_cells) or (T, n_cells, n_cells) destination distribution per origin.
        supply: (n_platforms, T) mean online drivers.
        platforms: platform names, e.g. ``("platform_1", ..., "platform_5")``.
        interval_minutes: length of one interval.
        fares: the fare schedule.
        trip_per_distance: intervals of driving per unit of grid distance (a trip lasts
            ``max(1, ceil(trip_per_distance * d))`` intervals).
        center: centre cell of the grid (ring 0); None picks the most central cell.
        description: free text (provenance).
    """

    name: str
    cells: tuple[str, ...]
    demand: np.ndarray
    od: np.ndarray
    supply: np.ndarray
    platforms: tuple[str, ...]
    interval_minutes: int = 15
    fares: Fares = field(default_factory=Fares)
    trip_per_distance: float = 0.7
    center: str | None = None
    description: str = ""

    def __post_init__(self) -> None:
        grid = HexGrid.from_cells(self.cells, center=self.center)
        # Store every per-cell array in the grid's action order.
        position = {c: k for k, c in enumerate(self.cells)}
        order = np.array([position[c] for c in grid.cells])
        demand = np.asarray(self.demand, dtype=np.float64)
        od = np.asarray(self.od, dtype=np.float64)
        supply = np.asarray(self.supply, dtype=np.float64)
        _check_shapes(len(self.cells), demand, od, supply, len(self.platforms))
        demand = demand[:, order, :]
        od = od[..., order, :][..., order]
        for arr in (demand, od, supply):
            arr.setflags(write=False)
        object.__setattr__(self, "cells", grid.cells)
        object.__setattr__(self, "center", grid.center)
        object.__setattr__(self, "demand", demand)
        object.__setattr__(self, "od", od)
        object.__setattr__(self, "supply", supply)
        object.__setattr__(self, "platforms", tuple(self.platforms))
        self.__dict__["grid"] = grid
        if self.interval_minutes <= 0 or 1440 % self.interval_minutes:
            raise ProfileError(f"interval_minutes must divide a day, got {self.interval_minutes}")
        if not self.trip_per_distance >= 0:
            raise ProfileError(f"trip_per_distance must be >= 0, got {self.trip_per_distance}")

    @cached_property
    def grid(self) -> HexGrid:
        return HexGrid.from_cells(self.cells, center=self.center)

    @property
    def n_intervals(self) -> int:
        return int(self.demand.shape[0])

    @property
    def n_cells(self) -> int:
        return len(self.cells)

    @property
    def n_platforms(self) -> int:
        return len(self.platforms)

    def od_at(self, t: int) -> np.ndarray:
        """The (n_cells, n_cells) destination distribution of interval t."""
        return self.od if self.od.ndim == 2 else self.od[t]


def _check_shapes(
    n: int, demand: np.ndarray, od: np.ndarray, supply: np.ndarray, n_platforms: int
) -> None:
    if demand.ndim != 3 or demand.shape[1:] != (n, N_TYPES):
        raise ProfileError(
            f"demand must have shape (T, n_cells={n}, {N_TYPES} order types), got {demand.shape}"
        )
    t = demand.shape[0]
    if t < 1:
        raise ProfileError("demand has no intervals")
    if od.shape not in ((n, n), (t, n, n)):
        raise ProfileError(
            f"od must have shape (n_cells, n_cells) = ({n}, {n}) or (T, n_cells, n_cells) = "
            f"({t}, {n}, {n}), got {od.shape}"
        )
    if n_platforms < 1:
        raise ProfileError("a profile needs at least one platform")
    if supply.shape != (n_platforms, t):
        raise ProfileError(
            f"supply must have shape (n_platforms={n_platforms}, T={t}), got {supply.shape}"
        )
    for name, arr in (("demand", demand), ("od", od), ("supply", supply)):
        if not np.all(np.isfinite(arr)):
            raise ProfileError(f"{name} must be finite (it holds NaN or inf)")
        if np.any(arr < 0):
            raise ProfileError(f"{name} must be non-negative (min {float(arr.min()):g})")
    sums = od.sum(axis=-1)
    bad = np.flatnonzero(~np.isclose(sums.reshape(-1), 1.0, rtol=0.0, atol=1e-6))
    if bad.size:
        where = np.unravel_index(bad[0], sums.shape)
        row = f"interval {where[0]}, origin {where[1]}" if od.ndim == 3 else f"origin {where[0]}"
        raise ProfileError(
            f"od rows must sum to 1 ({bad.size} do not; {row} sums to {float(sums[where]):.6g})"
        )


def save(profile: Profile, path: str | Path) -> Path:
    """Write ``profile`` to a versioned ``.npz`` file (atomically)."""
    path = Path(path)
    meta = {
        "format": PROFILE_FORMAT,
        "version": PROFILE_VERSION,
        "name": profile.name,
        "platforms": list(profile.platforms),
        "interval_minutes": profile.interval_minutes,
        "fares": profile.fares.to_dict(),
        "trip_per_distance": profile.trip_per_distance,
        "center": profile.center,
        "resolution": profile.grid.resolution,
        "description": profile.description,
    }
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(
        tmp,
        meta=np.array(json.dumps(meta)),
        cells=np.array(profile.cells),
        demand=profile.demand,
        od=profile.od,
        supply=profile.supply,
    )
    tmp.replace(path)
    return path


def load(path: str | Path) -> Profile:
    """Read a profile written by ``save`` (or ``marketsim calibrate``).

    Raises:
        ProfileError: unreadable file, unknown format or version, missing or ill-typed fields,
            inconsistent shapes, or a ``resolution`` that disagrees with the cells'.
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except FileNotFoundError:
        raise ProfileError(f"{path}: no such profile file") from None
    except IsADirectoryError:
        raise ProfileError(f"{path}: is a folder, not a profile file") from None
    except Exception as exc:  # zip, pickle or format errors all mean "not a profile"
        raise ProfileError(f"{path}: not a readable profile file ({exc})") from None
    if "meta" not in arrays:
        raise ProfileError(f"{path}: not a marketsim profile (no meta record)")
    try:
        meta = json.loads(str(arrays["meta"]))
    except json.JSONDecodeError as exc:
        raise ProfileError(f"{path}: not a marketsim profile (meta is not JSON: {exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != PROFILE_FORMAT:
        found = meta.get("format") if isinstance(meta, dict) else None
        raise ProfileError(
            f"{path}: not a marketsim profile (format {found!r}, expected {PROFILE_FORMAT!r})"
        )
    version = meta.get("version")
    if version != PROFILE_VERSION:
        newer = isinstance(version, int) and version > PROFILE_VERSION
        raise ProfileError(
            f"{path}: profile version {version!r} is not supported (this marketsim reads "
            f"version {PROFILE_VERSION}"
            + ("; the file was written by a newer marketsim)" if newer else ")")
        )
    missing = [k for k in ("cells", "demand", "od", "supply") if k not in arrays]
    missing += [f"meta.{k}" for k in _META_FIELDS if k not in meta]
    if missing:
        raise ProfileError(f"{path}: incomplete profile (missing {', '.join(missing)})")
    cells = arrays["cells"]
    if cells.ndim != 1 or cells.dtype.kind not in "US":
        raise ProfileError(
            f"{path}: cells must be a 1-D array of H3 ids, got {cells.dtype} of shape {cells.shape}"
        )
    for key in ("demand", "od", "supply"):
        if arrays[key].dtype.kind not in "iuf":
            raise ProfileError(f"{path}: {key} must be numeric, got dtype {arrays[key].dtype}")
    platforms = meta["platforms"]
    if not isinstance(platforms, list) or not all(isinstance(p, str) and p for p in platforms):
        raise ProfileError(f"{path}: meta.platforms must be a list of names, got {platforms!r}")
    if len(set(platforms)) != len(platforms):
        raise ProfileError(f"{path}: platform names repeat: {platforms}")
    if not isinstance(meta["fares"], dict):
        raise ProfileError(f"{path}: meta.fares must be a mapping, got {meta['fares']!r}")
    unknown = sorted(set(meta["fares"]) - {f.name for f in dataclasses.fields(Fares)})
    if unknown:
        raise ProfileError(f"{path}: meta.fares has unknown field(s) {', '.join(unknown)}")
    try:
        profile = Profile(
            name=str(meta["name"]),
            cells=tuple(str(c) for c in cells),
            demand=arrays["demand"],
            od=arrays["od"],
            supply=arrays["supply"],
            platforms=tuple(platforms),
            interval_minutes=int(meta["interval_minutes"]),
            fares=Fares(**meta["fares"]),
            trip_per_distance=float(meta["trip_per_distance"]),
            center=meta.get("center"),
            description=str(meta.get("description", "")),
        )
    except (ProfileError, ValueError, KeyError, TypeError) as exc:
        raise ProfileError(f"{path}: {exc}") from None
    resolution = meta.get("resolution")  # optional: files before it was recorded lack it
    if resolution is not None and resolution != profile.grid.resolution:
        raise ProfileError(
            f"{path}: meta.resolution is {resolution!r} but the cells are of resolution "
            f"{profile.grid.resolution}"
        )
    return profile


_META_FIELDS = ("name", "platforms", "interval_minutes", "fares", "trip_per_distance")


def get(profile: str | Path | Profile) -> Profile:
    """A profile by built-in name, by path, or as given."""
    if isinstance(profile, Profile):
        return profile
    if str(profile) in BUILTIN:
        return builtin(str(profile))
    return load(profile)


def interval_text(profile: str | Path | Profile, count: int | None = None) -> str:
    """ "15-minute interval" (or "96 intervals of 15 minutes" with ``count``), with the
    profile's own interval length; "interval" alone if the profile cannot be read."""
    try:
        minutes = get(profile).interval_minutes
    except (ProfileError, OSError, ValueError):
        return "interval" if count is None else f"{count} intervals"
    if count is None:
        return f"{minutes}-minute interval"
    return f"{count} intervals of {minutes} minutes"


_BUILTIN_CACHE: dict[str, Profile] = {}


def builtin(name: str) -> Profile:
    """A profile shipped with the package (``marketsim/core/data/<name>.npz``)."""
    if name not in BUILTIN:
        raise ProfileError(f"unknown built-in profile {name!r}; built-in: {', '.join(BUILTIN)}")
    if name not in _BUILTIN_CACHE:
        ref = resources.files("marketsim.core") / "data" / f"{name}.npz"
        with resources.as_file(ref) as p:
            _BUILTIN_CACHE[name] = load(p)
    return _BUILTIN_CACHE[name]


def beijing() -> Profile:
    """The default synthetic profile: 37 cells of resolution 6 over central Beijing."""
    return builtin("beijing")


def beijing_sparse() -> Profile:
    """The same 37 cells at a tenth of the volume: every platform is sparse (``SPARSE_PARAMS``)."""
    return builtin("beijing_sparse")


# --- synthetic markets -------------------------------------------------------------------------

# Hour-of-day shapes, as mixtures of Gaussian bumps (hour, width in hours, weight).
DEMAND_BUMPS = ((8.25, 1.3, 1.0), (18.5, 1.6, 1.05), (13.0, 3.5, 0.45))
DEMAND_NIGHT = 0.09
SUPPLY_BUMPS = ((9.5, 2.2, 0.85), (14.0, 4.0, 0.75))
SUPPLY_NIGHT = 0.45


@dataclass(frozen=True)
class SyntheticParams:
    """Parameters of ``synthetic_profile`` (defaults: the ``beijing`` profile).

    Densities are per cell at the busiest interval, so a larger radius means a larger city
    with the same density (radius 20: about 27 x 1,261 = 34,000 drivers at the peak;
    ``supply_scale=3`` and ``demand_scale=3`` give 100,000).

    Why the defaults (measured in ``docs/model.md`` and ``tests/test_facts.py``):

    - volume: about 39,000 orders a day and 1,000 drivers online at the peak in 37 cells of
      central Beijing, the scale of an integrator's five biggest platforms there; platform 1
      (a third of the fleet) holds several idle drivers in most cells, platform 5 (7%) one or
      none, as in the paper's contrast between its dense and sparse platforms (fact 6);
    - type shares 0.812/0.163/0.025 give the paper's 83.7% of orders requesting Discount
      Express; Standard-only riders are concentrated in the centre (``standard_decay``: about
      40% of the centre cell's orders, 4% of the outer ring's), a modelling choice the paper
      does not state but its story needs: the centre is rich in Standard-paying riders and
      short of drivers, the periphery holds discount riders and drivers to spare;
    - demand is concentrated in the centre (``demand_decay``) more than drivers are, because
      trips end near their origin (``od_decay``) and only weakly follow the busy cells
      (``od_pull`` < 1); the peaks hold more orders than there are drivers (supply does not
      follow the evening peak), while the night (``SUPPLY_NIGHT`` against ``DEMAND_NIGHT``)
      and the periphery have drivers to spare.

    Then a platform always accepting matches about 80% of its idle drivers, always accepting
    beats every other constant ratio, and a state-dependent rule beats always accepting by
    about 4.3%. ``SPARSE_PARAMS`` are the first profile's, a tenth of the volume
    (``beijing_sparse``).
    """

    peak_orders_per_cell: float = 25.0
    peak_drivers_per_cell: float = 27.0
    type_shares: tuple[float, float, float] = (0.812, 0.163, 0.025)
    platform_shares: tuple[float, ...] = (0.32, 0.27, 0.20, 0.14, 0.07)
    demand_decay: float = 0.33  # demand weight exp(-ring / (demand_decay * radius))
    od_decay: float = 0.8  # destination weight exp(-distance / od_decay) * demand weight ** od_pull
    od_pull: float = 0.25  # how strongly destinations follow the demand weights (0: not at all)
    cell_noise: float = 0.25  # lognormal sigma of per-cell demand weights
    trip_per_distance: float = 0.7
    # Standard-only (type 2) share of a cell's orders falls as exp(-ring / (standard_decay *
    # radius)), scaled so that the demand-weighted mean is type_shares[1]; types 1 and 3 share
    # the rest in their ratio. None: the same type mix in every cell.
    standard_decay: float | None = 0.45


# The first ``beijing`` profile, kept as ``beijing_sparse``: 3,600 orders and 74 drivers at the
# peak, so every platform holds zero or one idle driver in most cells (the paper's platform 5).
SPARSE_PARAMS = SyntheticParams(
    peak_orders_per_cell=2.3,
    peak_drivers_per_cell=2.0,
    type_shares=(0.747, 0.163, 0.090),
    platform_shares=(0.30, 0.25, 0.20, 0.15, 0.10),
    demand_decay=0.4,
    od_pull=0.35,
    standard_decay=None,
)


def hourly_shape(bumps: tuple[tuple[float, float, float], ...], floor: float, n: int) -> np.ndarray:
    """A smooth daily profile on ``n`` intervals, max 1: floor + sum of periodic bumps."""
    hours = (np.arange(n) + 0.5) * 24.0 / n
    shape = np.full(n, floor)
    for centre, width, weight in bumps:
        gap = np.minimum(np.abs(hours - centre), 24.0 - np.abs(hours - centre))
        shape += weight * np.exp(-0.5 * (gap / width) ** 2)
    return shape / shape.max()


def type_mix(p: SyntheticParams, ring_share: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """(n, 3) shares of order types 1, 2, 3 in each cell.

    Args:
        p: the parameters (``type_shares``, ``standard_decay``).
        ring_share: each cell's ring level over the grid's radius, in [0, 1].
        weight: each cell's demand weight; the demand-weighted mean of the mix is
            ``type_shares`` (normalised) whatever ``standard_decay`` is.
    """
    shares = np.asarray(p.type_shares, dtype=np.float64)
    shares = shares / shares.sum()
    if p.standard_decay is None:
        return np.tile(shares, (ring_share.size, 1))
    if not p.standard_decay > 0:
        raise ValueError(f"standard_decay must be > 0 or None, got {p.standard_decay}")
    standard = np.exp(-ring_share / p.standard_decay)
    standard *= shares[1] * weight.sum() / (weight @ standard)
    if standard.max() >= 1.0:
        raise ValueError(
            f"standard_decay {p.standard_decay} puts every order of the centre cell on type 2"
        )
    discount = shares[[0, 2]] / (shares[0] + shares[2])
    rest = 1.0 - standard
    return np.stack([rest * discount[0], standard, rest * discount[1]], axis=1)


def synthetic_profile(
    radius: int = 3,
    supply_scale: float = 1.0,
    demand_scale: float = 1.0,
    seed: int = 0,
    *,
    center: tuple[float, float] = DEFAULT_CENTER,
    resolution: int = DEFAULT_RESOLUTION,
    n_intervals: int = 96,
    params: SyntheticParams | None = None,
    name: str | None = None,
) -> Profile:
    """A synthetic market of any size around ``center``.

    Demand is concentrated in the centre (weights w decaying with ring level, with lognormal
    noise per cell), with morning and evening peaks; destinations are drawn with weight
    ``w ** od_pull * exp(-distance / od_decay)`` (short trips, weakly drawn to busy cells);
    supply rises in the morning and does not follow the evening peak; new drivers appear
    uniformly over cells (SPEC section 3).

    Args:
        radius: grid disk radius (3 gives the 37 cells of the default; 20 gives 1,261).
        supply_scale: multiplies every platform's mean online drivers.
        demand_scale: multiplies every mean arrival rate.
        seed: seed of the per-cell noise.
        params: the shape parameters (defaults: the ``beijing`` profile's).
    """
    if radius < 0:
        raise ValueError(f"radius must be >= 0, got {radius}")
    if supply_scale <= 0 or demand_scale <= 0:
        raise ValueError("supply_scale and demand_scale must be > 0")
    p = params or SyntheticParams()
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    grid = HexGrid.disk(center[0], center[1], resolution, radius)
    n = grid.n_cells
    ring = grid.ring.astype(np.float64)

    scale_r = max(radius, 1) * p.demand_decay
    weight = np.exp(-ring / scale_r) * rng.lognormal(0.0, p.cell_noise, n)
    weight /= weight.mean()

    t_shape = hourly_shape(DEMAND_BUMPS, DEMAND_NIGHT, n_intervals)
    mix = type_mix(p, ring / max(radius, 1), weight)
    demand = (
        demand_scale
        * p.peak_orders_per_cell
        * t_shape[:, None, None]
        * weight[None, :, None]
        * mix[None, :, :]
    )

    attract = weight[None, :] ** p.od_pull * np.exp(-grid.distance / p.od_decay)
    od = attract / attract.sum(axis=1, keepdims=True)

    s_shape = hourly_shape(SUPPLY_BUMPS, SUPPLY_NIGHT, n_intervals)
    pshares = np.asarray(p.platform_shares, dtype=np.float64)
    pshares = pshares / pshares.sum()
    supply = supply_scale * p.peak_drivers_per_cell * n * pshares[:, None] * s_shape[None, :]

    return Profile(
        name=name or f"synthetic_r{radius}",
        cells=grid.cells,
        demand=demand,
        od=od,
        supply=supply,
        platforms=tuple(f"platform_{k + 1}" for k in range(len(pshares))),
        interval_minutes=1440 // n_intervals,
        trip_per_distance=p.trip_per_distance,
        center=grid.center,
        description=(
            f"synthetic profile: radius {radius}, supply x{supply_scale}, demand x{demand_scale},"
            f" seed {seed}"
        ),
    )


def cell_latlng(cells: tuple[str, ...]) -> np.ndarray:
    """(n, 2) latitude and longitude of cell centres."""
    return np.array([h3.cell_to_latlng(c) for c in cells])
