"""Rank-based prioritised experience replay (Schaul et al. 2016), as used by pi-DDPG.

The paper samples transition j with probability (its P(j) equation)

    P(j) = D_j^alpha / sum_k D_k^alpha,    D_j = 1 / rank(j),

where rank 1 is the transition with the largest |TD error| delta_j, and corrects the bias with
the importance-sampling weight

    w_j = (1/S * 1/P(j))^beta = 1 / (S^beta * P(j)^beta),

S being the number of stored transitions and beta annealed linearly from ``beta0`` to 1. The
critic then minimises the weighted loss L = 1/N * sum_j w_j * delta_j^2 over a minibatch of
N = min(|R|, 128) transitions. New transitions enter at the top priority (the largest |TD| seen
so far), so each is replayed at least once soon after it arrives.

Data structures (nothing is re-sorted on ``sample``):

* ``_priority[slot]``: the latest |TD| of each slot (new slots get the running maximum).
* ``_order[:S]``: slots by rank, stored *reversed* (``_order[S - r]`` has rank r) so that
  inserting a new transition at rank 1 while the buffer fills is an O(1) append. When the ring
  is full, the overwritten slot is removed from its position and appended at rank 1 (an O(S)
  memmove and search, about 45 us at S = 100,000).
* ``update_priorities`` writes |TD| into ``_priority`` and, every ``sort_every`` calls,
  re-sorts ``_order`` by priority (a stable sort of the current order, so ties keep their
  current relative order: transitions tied at the maximum stay newest first).
* ``_cum[r - 1] = sum_{k<=r} k^-alpha``, tabulated once for r = 1..capacity. It does not depend
  on S, so the strata for *any* size S and batch size B come straight from it: stratum i
  (i = 0..B-1) is the rank range whose cumulative mass lies in [i/B, (i+1)/B) of ``_cum[S-1]``.
  ``sample`` draws u_i uniformly in stratum i and maps it to a rank by binary search
  (O(B log S)), then rank -> slot through ``_order``. This replaces the per-(S, B, alpha) cache
  of segment boundaries suggested by Schaul et al.: nothing needs recomputing when S changes.

Exact vs approximate:

* Exact: given the stored order, the sampling distribution is exactly P(rank): drawing u_i
  uniformly in [i/B, (i+1)/B) and inverting the CDF gives every draw the density P restricted
  to its stratum, so the expected number of draws of rank r per batch is B * P(r). (Schaul et
  al. instead pick a rank uniformly *within* each stratum, a piecewise-uniform approximation of
  P; this inverse-CDF version costs the same and is exact.) The weights use the P of the rank
  actually sampled, so they are exact for the distribution used. ``probabilities()`` reports
  that same distribution.
* Exact: a newly added transition is at rank 1 immediately (and so always in the first
  stratum), pushing the others down by one rank.
* Approximate: between re-sorts the ranks are stale. A slot whose |TD| changes keeps its old
  rank until the next re-sort, which happens after every ``sort_every`` calls of
  ``update_priorities`` (default ``min(capacity, 1000)``). ``sort_every=1`` makes the ranks
  exact after every update at O(S log S) per call.

Importance weights are normalised by their maximum over the *batch* (as Schaul et al. do), not
over the whole buffer, so the largest weight of every batch is exactly 1 and the scale of the
update changes slightly with the batch's composition. A batch is returned in stratum order
(first entry from the highest-priority stratum); it may contain a slot more than once when that
slot's P exceeds 1/B. Duplicate indices in ``update_priorities`` keep one of the values given
(numpy keeps the last). A slot overwritten by ``add`` between ``sample`` and
``update_priorities`` gets the old transition's |TD|; call them in the usual order (add, sample,
update) to avoid it.

Timing (``.venv/bin/python -m agents.replay``: capacity 100,000, full, batch 128, one scalar
float32 field so the field copy is negligible, default ``sort_every`` = 1000, 5000 steps, on a
2-core CPU; three runs): ``sample`` + ``update_priorities`` took 80-92 us per step on average
(``sample`` 50-57 us, ``update_priorities`` 31-35 us including the amortised re-sort, one
~13 ms stable sort per 1000 calls); ``add`` into the full buffer took 55-76 us.
"""

from __future__ import annotations

import copy
import time
from typing import Any, NamedTuple

import numpy as np

_STATE_VERSION = 1


class ReplayBatch(NamedTuple):
    """A sampled minibatch.

    Attributes:
        fields: each field stacked over the batch, shape (B, *field_shape); copies, safe to keep.
        indices: (B,) int64 slot indices, to pass back to ``update_priorities``.
        weights: (B,) float32 importance weights w_j = (S * P(j))^-beta / max over the batch.
    """

    fields: dict[str, np.ndarray]
    indices: np.ndarray
    weights: np.ndarray


class RankPrioritizedReplay:
    """A ring buffer of transitions sampled by rank-based priority (see the module docstring).

    Args:
        capacity: maximum number of transitions; the oldest is overwritten when full. >= 1.
        fields: name -> (shape, dtype) of each stored field, e.g.
            ``{"obs": ((7, 15, 15), np.float32), "reward": ((), "float32")}``.
        rng: the generator behind every random draw (its state is part of ``state_dict``).
        alpha: priority exponent in P(j) = D_j^alpha / sum_k D_k^alpha; 0 is uniform. >= 0.
        beta0: initial importance-sampling exponent, annealed linearly to 1. In [0, 1].
        beta_steps: number of ``sample`` calls over which beta goes from beta0 to 1 (0: beta is
            1 from the start).
        sort_every: re-sort the ranks after this many ``update_priorities`` calls; None means
            ``min(capacity, 1000)``. 1 keeps the ranks exact.

    Raises:
        ValueError: on an invalid argument.
    """

    def __init__(
        self,
        capacity: int,
        fields: dict[str, tuple[tuple[int, ...], np.dtype | str]],
        rng: np.random.Generator,
        alpha: float = 0.7,
        beta0: float = 0.5,
        beta_steps: int = 100_000,
        sort_every: int | None = None,
    ) -> None:
        if int(capacity) != capacity or capacity < 1:
            raise ValueError(f"capacity must be an integer >= 1, got {capacity!r}")
        if not np.isfinite(alpha) or alpha < 0:
            raise ValueError(f"alpha must be >= 0, got {alpha!r}")
        if not 0.0 <= beta0 <= 1.0:
            raise ValueError(f"beta0 must be in [0, 1], got {beta0!r}")
        if int(beta_steps) != beta_steps or beta_steps < 0:
            raise ValueError(f"beta_steps must be an integer >= 0, got {beta_steps!r}")
        if sort_every is None:
            sort_every = min(int(capacity), 1000)
        if int(sort_every) != sort_every or sort_every < 1:
            raise ValueError(f"sort_every must be an integer >= 1, got {sort_every!r}")
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        if not fields:
            raise ValueError("fields must name at least one field")

        self.capacity = int(capacity)
        self.alpha = float(alpha)
        self.beta0 = float(beta0)
        self.beta_steps = int(beta_steps)
        self.sort_every = int(sort_every)
        self._rng = rng

        self._specs: dict[str, tuple[tuple[int, ...], np.dtype]] = {}
        for name, spec in fields.items():
            if not isinstance(name, str) or not name.isidentifier() or name == "self":
                raise ValueError(f"field name {name!r} must be a Python identifier other than self")
            try:
                shape, dtype = spec
                shape = tuple(int(d) for d in shape)
                dtype = np.dtype(dtype)
            except (TypeError, ValueError) as err:
                raise ValueError(
                    f"field {name!r}: expected (shape tuple, dtype), got {spec!r}"
                ) from err
            if any(d < 0 for d in shape):
                raise ValueError(f"field {name!r}: negative dimension in shape {shape}")
            self._specs[name] = (shape, dtype)
        self._data = {
            name: np.zeros((self.capacity, *shape), dtype=dtype)
            for name, (shape, dtype) in self._specs.items()
        }

        self._priority = np.zeros(self.capacity, dtype=np.float64)
        self._order = np.zeros(self.capacity, dtype=np.int64)  # reversed: _order[S - r] has rank r
        self._ptr = 0  # next slot to write
        self._size = 0
        self._max_priority = 1.0  # Schaul et al.: the first transition gets priority 1
        self._sample_steps = 0  # number of sample() calls, drives beta's annealing
        self._updates_since_sort = 0
        # Unnormalised CDF over ranks: _cum[r - 1] = sum_{k <= r} k^-alpha (denominator of P(j)
        # for S = r). Independent of S, so the strata for every S come from this one table.
        self._cum = np.cumsum(np.arange(1, self.capacity + 1, dtype=np.float64) ** -self.alpha)

    def __len__(self) -> int:
        return self._size

    @property
    def beta(self) -> float:
        """The importance-sampling exponent the next ``sample`` call will use."""
        if self.beta_steps == 0:
            return 1.0
        frac = min(1.0, self._sample_steps / self.beta_steps)
        return self.beta0 + (1.0 - self.beta0) * frac

    def add(self, **values: Any) -> int:
        """Store one transition at top priority (rank 1); overwrite the oldest when full.

        Args:
            **values: one array-like per field, of exactly that field's shape and a dtype that
                casts to the field's dtype within the same kind (e.g. float64 -> float32).

        Returns:
            The slot index written.

        Raises:
            ValueError: if a field is missing or unknown, or a value has the wrong shape or an
                incompatible dtype (the message names the field).
        """
        missing = [name for name in self._specs if name not in values]
        unknown = [name for name in values if name not in self._specs]
        if missing or unknown:
            raise ValueError(
                f"add() needs exactly the fields {list(self._specs)}; "
                f"missing {missing}, unknown {unknown}"
            )
        arrays = {}
        for name, (shape, dtype) in self._specs.items():
            arr = np.asarray(values[name])
            if arr.shape != shape:
                raise ValueError(f"field {name!r}: expected shape {shape}, got {arr.shape}")
            if not np.can_cast(arr.dtype, dtype, casting="same_kind"):
                raise ValueError(f"field {name!r}: cannot store dtype {arr.dtype} as {dtype}")
            arrays[name] = arr
        # Validate everything before writing, so a bad call leaves the buffer untouched.
        slot = self._ptr
        for name, arr in arrays.items():
            self._data[name][slot] = arr

        if self._size < self.capacity:
            # The slot is new: append it at the end of the reversed order, i.e. rank 1.
            self._order[self._size] = slot
            self._size += 1
        else:
            # The slot is being reused: move it from its old rank to rank 1, shifting the
            # transitions ranked above it down by one.
            size = self._size
            pos = int(np.flatnonzero(self._order[:size] == slot)[0])
            self._order[pos : size - 1] = self._order[pos + 1 : size]
            self._order[size - 1] = slot
        # Top priority = the largest |TD| seen so far (tied at the top at the next re-sort).
        self._priority[slot] = self._max_priority
        self._ptr = (slot + 1) % self.capacity
        return slot

    def sample(self, batch_size: int) -> ReplayBatch:
        """Draw a stratified minibatch of N = min(batch_size, len(self)) transitions.

        Stratum i of N holds probability mass [i/N, (i+1)/N) of P over the ranks; one rank is
        drawn from each (exactly by inverse CDF), so the batch is in stratum order. Advances
        beta's annealing by one step (this call uses the value of ``beta`` before the call).

        Args:
            batch_size: requested batch size, >= 1.

        Returns:
            The batch: stacked fields, slot indices and importance weights (max 1).

        Raises:
            ValueError: if the buffer is empty or batch_size < 1.
        """
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        if self._size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        size = self._size
        n = min(int(batch_size), size)
        total = self._cum[size - 1]
        # One uniform per stratum, in units of the unnormalised cumulative mass.
        u = (np.arange(n) + self._rng.random(n)) * (total / n)
        # rank r is hit when _cum[r - 2] <= u < _cum[r - 1]; clip guards float rounding at the top.
        ranks = np.searchsorted(self._cum[:size], u, side="right") + 1
        np.minimum(ranks, size, out=ranks)
        indices = self._order[size - ranks]

        # P(j) = (1/rank)^alpha / sum_k (1/k)^alpha;  w_j = (S * P(j))^-beta, normalised by the
        # batch maximum so that the weighted loss L = 1/N sum w_j delta_j^2 only ever scales
        # updates down (Schaul et al. 2016, section 3.4).
        prob = ranks.astype(np.float64) ** -self.alpha / total
        beta = self.beta
        weights = (size * prob) ** -beta
        weights /= weights.max()
        self._sample_steps += 1

        batch_fields = {name: arr[indices] for name, arr in self._data.items()}
        return ReplayBatch(batch_fields, indices.astype(np.int64), weights.astype(np.float32))

    def update_priorities(self, indices: np.ndarray, td_errors: np.ndarray) -> None:
        """Set the priority of the given slots to |TD error|; re-sort every ``sort_every`` calls.

        Ranks change only at the re-sort (see the module docstring); until then ``sample`` and
        ``probabilities`` use the previous order.

        Args:
            indices: (B,) slot indices, as returned in ``ReplayBatch.indices``.
            td_errors: (B,) TD errors delta_j of those slots (sign ignored), finite.

        Raises:
            ValueError: on mismatched shapes, out-of-range indices or non-finite TD errors.
        """
        indices = np.asarray(indices)
        td = np.abs(np.asarray(td_errors, dtype=np.float64))
        if indices.ndim != 1 or td.shape != indices.shape:
            raise ValueError(
                f"indices and td_errors must be 1-D of the same length, got {indices.shape} "
                f"and {td.shape}"
            )
        if indices.size:
            if not np.issubdtype(indices.dtype, np.integer):
                raise ValueError(f"indices must be integers, got dtype {indices.dtype}")
            if indices.min() < 0 or indices.max() >= self._size:
                raise ValueError(f"indices must lie in [0, {self._size}), got {indices}")
            if not np.all(np.isfinite(td)):
                raise ValueError("td_errors must be finite")
            self._priority[indices] = td
            self._max_priority = max(self._max_priority, float(td.max()))
        self._updates_since_sort += 1
        if self._updates_since_sort >= self.sort_every:
            self._resort()

    def _resort(self) -> None:
        """Re-rank all stored slots by priority (ascending in the reversed order)."""
        size = self._size
        current = self._order[:size]
        # A stable sort of the current order: ties keep their relative order, so transitions
        # tied at the maximum priority (e.g. new ones) stay newest first.
        self._order[:size] = current[np.argsort(self._priority[current], kind="stable")]
        self._updates_since_sort = 0

    def probabilities(self) -> np.ndarray:
        """P(j) = (1/rank(j))^alpha / sum_k (1/k)^alpha for slots 0..len-1, under the stored ranks.

        This is the distribution ``sample`` draws from (ranks as of the last re-sort, with newer
        transitions inserted at the top).
        """
        size = self._size
        prob = np.empty(size, dtype=np.float64)
        if size:
            # _order[i] has rank size - i.
            ranks = np.arange(size, 0, -1, dtype=np.float64)
            prob[self._order[:size]] = ranks**-self.alpha / self._cum[size - 1]
        return prob

    def state_dict(self) -> dict:
        """Everything needed to continue bit for bit, as copies (numpy arrays and builtins).

        Includes the stored transitions, ring pointer, size, priorities, rank order, running
        maximum priority, beta's step counter, updates since the last re-sort, the
        configuration, and the state of the rng's bit generator.
        """
        size = self._size
        return {
            "version": _STATE_VERSION,
            "capacity": self.capacity,
            "alpha": self.alpha,
            "beta0": self.beta0,
            "beta_steps": self.beta_steps,
            "sort_every": self.sort_every,
            "fields": {name: (shape, dtype.str) for name, (shape, dtype) in self._specs.items()},
            "data": {name: arr[:size].copy() for name, arr in self._data.items()},
            "priority": self._priority[:size].copy(),
            "order": self._order[:size].copy(),
            "ptr": self._ptr,
            "size": size,
            "max_priority": self._max_priority,
            "sample_steps": self._sample_steps,
            "updates_since_sort": self._updates_since_sort,
            "rng": copy.deepcopy(self._rng.bit_generator.state),
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore a ``state_dict``, including the rng's state (set on this buffer's rng).

        Raises:
            ValueError: if the state was saved with a different capacity, alpha or fields, or
                is internally inconsistent.
        """
        if state.get("version") != _STATE_VERSION:
            raise ValueError(f"unsupported replay state version {state.get('version')!r}")
        if state["capacity"] != self.capacity:
            raise ValueError(f"state has capacity {state['capacity']}, buffer has {self.capacity}")
        if state["alpha"] != self.alpha:
            raise ValueError(f"state has alpha {state['alpha']}, buffer has {self.alpha}")
        mine = {name: (shape, dtype.str) for name, (shape, dtype) in self._specs.items()}
        theirs = {
            name: (tuple(shape), np.dtype(dt).str) for name, (shape, dt) in state["fields"].items()
        }
        if mine != theirs:
            raise ValueError(f"state has fields {theirs}, buffer has {mine}")
        size = int(state["size"])
        ptr = int(state["ptr"])
        order = np.asarray(state["order"], dtype=np.int64)
        if not 0 <= size <= self.capacity or not 0 <= ptr < self.capacity:
            raise ValueError(f"inconsistent state: size {size}, ptr {ptr}")
        if order.shape != (size,) or not np.array_equal(np.sort(order), np.arange(size)):
            raise ValueError("inconsistent state: order is not a permutation of the slots")

        for name, arr in self._data.items():
            arr[:size] = state["data"][name]
            arr[size:] = 0
        self._priority[:] = 0.0
        self._priority[:size] = state["priority"]
        self._order[:] = 0
        self._order[:size] = order
        self._ptr = ptr
        self._size = size
        self._max_priority = float(state["max_priority"])
        self.beta0 = float(state["beta0"])
        self.beta_steps = int(state["beta_steps"])
        self.sort_every = int(state["sort_every"])
        self._sample_steps = int(state["sample_steps"])
        self._updates_since_sort = int(state["updates_since_sort"])
        self._rng.bit_generator.state = copy.deepcopy(state["rng"])


def _benchmark(capacity: int = 100_000, batch_size: int = 128, steps: int = 5000) -> None:
    """Time sample + update_priorities on a full buffer (``python -m agents.replay``)."""
    rng = np.random.default_rng(0)
    buf = RankPrioritizedReplay(capacity, {"x": ((), np.float32)}, rng)
    for i in range(capacity):
        buf.add(x=np.float32(i))
    for _ in range(buf.sort_every):  # give every slot a priority and reach a sorted state
        batch = buf.sample(batch_size)
        buf.update_priorities(batch.indices, rng.standard_normal(len(batch.indices)))

    tds = rng.standard_normal((steps, batch_size))
    t_sample = t_update = 0.0
    for k in range(steps):
        t0 = time.perf_counter()
        batch = buf.sample(batch_size)
        t1 = time.perf_counter()
        buf.update_priorities(batch.indices, tds[k])
        t2 = time.perf_counter()
        t_sample += t1 - t0
        t_update += t2 - t1
    n_add = 2000
    t0 = time.perf_counter()
    for i in range(n_add):
        buf.add(x=np.float32(i))
    t_add = time.perf_counter() - t0
    us = 1e6 / steps
    print(
        f"capacity {capacity}, batch {batch_size}, sort_every {buf.sort_every}, {steps} steps: "
        f"sample {t_sample * us:.1f} us + update_priorities {t_update * us:.1f} us = "
        f"{(t_sample + t_update) * us:.1f} us per step; add (full) {t_add * 1e6 / n_add:.1f} us"
    )


def recency(
    alpha: float, days: int = 100, day: int = 96, batch_size: int = 128, seed: int = 0
) -> tuple[float, float]:
    """How much of a batch comes from the last day's transitions, one update per interval as
    the learners do, with |TD| errors drawn as |N(0, 1)| (``python -m agents.replay
    --recency``). Returns the mean share over all updates and over the last fifth of them;
    uniform sampling would give day / stored transitions."""
    rng = np.random.default_rng(seed)
    buf = RankPrioritizedReplay(
        50_000, {"t": ((), np.int64)}, np.random.default_rng(seed + 1), alpha=alpha
    )
    shares = []
    for t in range(days * day):
        buf.add(t=np.int64(t))
        if len(buf) < batch_size:
            continue
        batch = buf.sample(batch_size)
        shares.append(float(np.mean(batch.fields["t"] > t - day)))
        buf.update_priorities(batch.indices, np.abs(rng.standard_normal(batch_size)))
    tail = shares[-len(shares) // 5 :]
    return float(np.mean(shares)), float(np.mean(tail))


if __name__ == "__main__":
    import sys

    if "--recency" in sys.argv:
        for a in (0.7, 0.0):
            share, late = recency(a)
            print(
                f"alpha {a}: {100 * share:.1f}% of each batch from the last 96 transitions "
                f"(last 20 of 100 days: {100 * late:.1f}%)"
            )
    else:
        _benchmark()
