"""Tests of agents.replay: rank-based prioritised replay (Schaul et al. 2016, as in pi-DDPG).

Expected values are computed here from the paper's formulas, independently of the buffer:
P(j) = (1/rank(j))^alpha / sum_k (1/k)^alpha with rank 1 = largest |TD|, and
w_j = (S * P(j))^-beta normalised by the batch maximum.
"""

from __future__ import annotations

import numpy as np
import pytest

from agents.replay import RankPrioritizedReplay, ReplayBatch

FIELDS = {"obs": ((3, 2), np.float32), "reward": ((), np.float32), "done": ((), np.bool_)}


def make_buffer(capacity: int = 50, seed: int = 0, **kwargs) -> RankPrioritizedReplay:
    return RankPrioritizedReplay(capacity, FIELDS, np.random.default_rng(seed), **kwargs)


def add_n(buf: RankPrioritizedReplay, n: int, start: int = 0) -> list[int]:
    """Add n transitions whose reward is their sequence number (to identify them later)."""
    return [
        buf.add(obs=np.full((3, 2), i, np.float32), reward=float(i), done=bool(i % 2))
        for i in range(start, start + n)
    ]


def ranks_of(td: np.ndarray) -> np.ndarray:
    """rank[slot] with rank 1 = largest |td| (td distinct in these tests)."""
    order = np.argsort(-np.abs(td))
    ranks = np.empty(len(td), dtype=np.int64)
    ranks[order] = np.arange(1, len(td) + 1)
    return ranks


def rank_probability(ranks: np.ndarray, size: int, alpha: float) -> np.ndarray:
    """The paper's P(j) for the given ranks in a buffer of ``size`` transitions."""
    return (1.0 / ranks) ** alpha / np.sum((1.0 / np.arange(1, size + 1)) ** alpha)


def filled_with_td(
    size: int = 50, alpha: float = 0.7, seed: int = 0, capacity: int | None = None, **kwargs
):
    """``size`` transitions (capacity ``size`` unless given), with distinct known TD errors.

    sort_every=1, so the ranks are exact after the update.
    """
    buf = make_buffer(capacity or size, seed=seed, alpha=alpha, sort_every=1, **kwargs)
    add_n(buf, size)
    td = np.random.default_rng(123).permutation(size) * 0.1 + 0.05  # distinct, in random order
    td *= np.where(np.arange(size) % 3 == 0, -1.0, 1.0)  # the sign must not matter
    buf.update_priorities(np.arange(size), td)
    return buf, td


# --- the sampling distribution ------------------------------------------------------------


@pytest.mark.parametrize("alpha", [0.0, 0.7, 1.3])
def test_probabilities_follow_rank_formula(alpha: float) -> None:
    buf, td = filled_with_td(50, alpha=alpha)
    expected = rank_probability(ranks_of(td), 50, alpha)
    np.testing.assert_allclose(buf.probabilities(), expected, rtol=1e-12)
    assert buf.probabilities().sum() == pytest.approx(1.0)


def test_empirical_frequencies_match_rank_formula() -> None:
    """Chi-square test of per-slot sampling counts against P(j), 20,000 batches of 10.

    Under i.i.d. multinomial sampling Pearson's statistic is ~ chi2(49) (mean 49, sd ~9.9);
    stratified sampling only lowers its variance, so mean + 6 sd (~108) is a bound the correct
    sampler exceeds with probability well below 1e-6 (and the seed is fixed). Alpha ignored
    (uniform), or the ranks reversed, gives a statistic in the tens of thousands.
    """
    size, batch, n_batches = 50, 10, 20_000
    buf, td = filled_with_td(size)
    counts = np.zeros(size)
    for _ in range(n_batches):
        np.add.at(counts, buf.sample(batch).indices, 1)
    expected = n_batches * batch * rank_probability(ranks_of(td), size, 0.7)
    chi2 = float(np.sum((counts - expected) ** 2 / expected))
    df = size - 1
    assert chi2 < df + 6 * np.sqrt(2 * df), chi2
    # Plus a per-slot check: every count within 5 binomial sd of its expectation.
    n = n_batches * batch
    p = expected / n
    assert np.all(np.abs(counts - expected) < 5 * np.sqrt(n * p * (1 - p)) + 1)


def test_each_draw_comes_from_its_stratum() -> None:
    """Draw i of a batch of B has a rank whose CDF interval meets [i/B, (i+1)/B)."""
    size, batch = 50, 12
    buf, td = filled_with_td(size)
    ranks = ranks_of(td)
    cdf = np.concatenate([[0.0], np.cumsum(rank_probability(np.arange(1, size + 1), size, 0.7))])
    lo, hi = np.arange(batch) / batch, np.arange(1, batch + 1) / batch
    for _ in range(200):
        r = ranks[buf.sample(batch).indices]
        assert np.all(cdf[r - 1] < hi + 1e-12) and np.all(cdf[r] > lo - 1e-12)
        assert np.all(np.diff(r) >= 0)  # strata are in rank order


def test_batch_size_is_capped_by_buffer_size() -> None:
    buf = make_buffer(20)
    add_n(buf, 5)
    batch = buf.sample(128)
    assert isinstance(batch, ReplayBatch)
    assert batch.indices.shape == (5,) and batch.indices.dtype == np.int64
    assert batch.weights.shape == (5,) and batch.weights.dtype == np.float32
    assert batch.fields["obs"].shape == (5, 3, 2) and batch.fields["obs"].dtype == np.float32
    assert batch.fields["reward"].shape == (5,) and batch.fields["done"].dtype == np.bool_
    # The fields belong to the sampled slots (slot i holds transition i here).
    np.testing.assert_array_equal(batch.fields["reward"], batch.indices.astype(np.float32))


# --- importance weights and beta annealing ------------------------------------------------


def test_weights_follow_formula_with_beta_annealing() -> None:
    size, batch, beta0, beta_steps = 50, 16, 0.4, 10
    buf, td = filled_with_td(size, beta0=beta0, beta_steps=beta_steps)
    ranks = ranks_of(td)
    assert buf.beta == pytest.approx(beta0)
    for k in range(15):
        beta = beta0 + (1 - beta0) * min(1.0, k / beta_steps)
        assert buf.beta == pytest.approx(beta)
        b = buf.sample(batch)
        raw = (size * rank_probability(ranks[b.indices], size, 0.7)) ** -beta
        np.testing.assert_allclose(b.weights, raw / raw.max(), rtol=1e-6)
        assert b.weights.max() == 1.0 and np.all(b.weights > 0)
        # Low-rank (rare) transitions get the largest weights.
        assert b.weights[np.argmax(ranks[b.indices])] == 1.0
    assert buf.beta == 1.0


def test_beta_steps_zero_means_full_correction() -> None:
    buf, td = filled_with_td(30, beta0=0.0, beta_steps=0)
    assert buf.beta == 1.0
    b = buf.sample(8)
    raw = 1.0 / (30 * rank_probability(ranks_of(td)[b.indices], 30, 0.7))
    np.testing.assert_allclose(b.weights, raw / raw.max(), rtol=1e-6)


# --- priorities of new transitions and rank updates ----------------------------------------


def test_new_transition_enters_at_rank_one() -> None:
    buf_cap, td = filled_with_td(50, capacity=60)
    (new,) = add_n(buf_cap, 1, start=50)
    assert new == 50
    # P(1) * 16 > 1 for S = 51, so the first stratum holds rank 1 only.
    ranks = np.concatenate([ranks_of(td) + 1, [1]])
    np.testing.assert_allclose(buf_cap.probabilities(), rank_probability(ranks, 51, 0.7))
    for _ in range(20):
        assert buf_cap.sample(16).indices[0] == new
    # The new slot carries the largest |TD| seen so far, so a re-sort keeps it at the top
    # (tied with the old maximum and ahead of it, being newer).
    buf_cap.update_priorities(np.array([0, 1]), np.array([0.01, 0.02]))
    assert np.argmax(buf_cap.probabilities()) == new


def test_new_priority_is_max_td_ever_seen() -> None:
    buf, td = filled_with_td(20, capacity=30)
    buf.update_priorities(np.array([3]), np.array([100.0]))  # the maximum seen...
    buf.update_priorities(np.array([3]), np.array([0.001]))  # ...then lowered again
    (new,) = add_n(buf, 1, start=20)
    (newer,) = add_n(buf, 1, start=21)
    # A re-sort (sort_every=1) ranks both above everything: priority 100 > any current |TD|.
    buf.update_priorities(np.array([0]), np.array([td[0]]))
    prob = buf.probabilities()
    top_two = set(np.argsort(-prob)[:2])
    assert top_two == {new, newer}
    assert prob[newer] > prob[new]  # tied priorities: the newer one first
    assert prob[3] == prob.min()


def test_resort_keeps_tied_new_transitions_newest_first() -> None:
    """Ties at the maximum are broken by age, also across the ring's wrap-around."""
    buf, td = filled_with_td(100, capacity=120)
    slots = add_n(buf, 50, start=100)  # slots 100..119 then 0..29, all tied at the maximum
    assert slots == [*range(100, 120), *range(30)]
    buf.update_priorities(np.array([50]), np.array([td[50]]))  # triggers a re-sort
    ranks = np.empty(120, dtype=np.int64)
    ranks[slots[::-1]] = np.arange(1, 51)  # newest first
    old = np.arange(30, 100)
    ranks[old[np.argsort(-np.abs(td[old]))]] = np.arange(51, 121)
    np.testing.assert_allclose(buf.probabilities(), rank_probability(ranks, 120, 0.7))


def test_overwritten_slot_enters_at_rank_one() -> None:
    cap = 10
    buf, td = filled_with_td(cap)
    slot = add_n(buf, 1, start=cap)[0]
    assert slot == 0 and len(buf) == cap
    # Slot 0 is now rank 1; the other slots keep their relative order, one rank lower.
    others = np.arange(1, cap)
    ranks = np.empty(cap, dtype=np.int64)
    ranks[0] = 1
    ranks[others[np.argsort(-np.abs(td[others]))]] = np.arange(2, cap + 1)
    np.testing.assert_allclose(buf.probabilities(), rank_probability(ranks, cap, 0.7))


def test_ranks_are_stale_until_resort() -> None:
    """With sort_every=3 the new priorities take effect at the third update, not before."""
    size = 20
    buf = make_buffer(size, sort_every=3)
    add_n(buf, size)
    before = buf.probabilities()
    # Before any update the ranks are by insertion: newest first.
    np.testing.assert_allclose(before, rank_probability(np.arange(size, 0, -1), size, 0.7))
    td = np.random.default_rng(5).permutation(size) + 1.0
    buf.update_priorities(np.arange(size), td)
    buf.update_priorities(np.arange(size), td)
    np.testing.assert_array_equal(buf.probabilities(), before)
    buf.update_priorities(np.arange(size), td)
    np.testing.assert_allclose(buf.probabilities(), rank_probability(ranks_of(td), size, 0.7))


def test_default_sort_every() -> None:
    assert make_buffer(50).sort_every == 50
    assert make_buffer(5000).sort_every == 1000


# --- ring buffer and validation -----------------------------------------------------------


def test_ring_overwrites_oldest() -> None:
    buf = make_buffer(4)
    slots = add_n(buf, 6)
    assert slots == [0, 1, 2, 3, 0, 1]
    assert len(buf) == 4
    data = buf.state_dict()["data"]
    np.testing.assert_array_equal(data["reward"], [4, 5, 2, 3])
    np.testing.assert_array_equal(data["obs"][0], np.full((3, 2), 4))
    seen = set()
    for _ in range(50):
        b = buf.sample(4)
        np.testing.assert_array_equal(b.fields["reward"], data["reward"][b.indices])
        seen.update(b.fields["reward"].tolist())
    assert seen == {2.0, 3.0, 4.0, 5.0}


def test_add_validates_fields() -> None:
    buf = make_buffer(5)
    with pytest.raises(ValueError, match="'obs'"):
        buf.add(obs=np.zeros((2, 3)), reward=0.0, done=False)
    with pytest.raises(ValueError, match="'reward'"):
        buf.add(obs=np.zeros((3, 2)), reward=np.zeros(1), done=False)
    with pytest.raises(ValueError, match="missing \\['done'\\]"):
        buf.add(obs=np.zeros((3, 2)), reward=0.0)
    with pytest.raises(ValueError, match="unknown \\['extra'\\]"):
        buf.add(obs=np.zeros((3, 2)), reward=0.0, done=False, extra=1)
    int_buf = RankPrioritizedReplay(3, {"count": ((), np.int64)}, np.random.default_rng(0))
    with pytest.raises(ValueError, match="'count'"):
        int_buf.add(count=1.5)
    assert len(buf) == 0 and len(int_buf) == 0  # failed adds store nothing


@pytest.mark.parametrize(
    "kwargs",
    [{"capacity": 0}, {"alpha": -0.1}, {"beta0": 1.5}, {"beta0": -0.1}, {"sort_every": 0}],
)
def test_constructor_validates(kwargs: dict) -> None:
    args = {"capacity": 10, **kwargs}
    with pytest.raises(ValueError):
        RankPrioritizedReplay(fields=FIELDS, rng=np.random.default_rng(0), **args)


def test_sample_and_update_validate() -> None:
    buf = make_buffer(10)
    with pytest.raises(ValueError, match="empty"):
        buf.sample(4)
    add_n(buf, 3)
    with pytest.raises(ValueError):
        buf.update_priorities(np.array([3]), np.array([1.0]))  # slot 3 not stored yet
    with pytest.raises(ValueError):
        buf.update_priorities(np.array([0, 1]), np.array([1.0]))
    with pytest.raises(ValueError):
        buf.update_priorities(np.array([0]), np.array([np.nan]))


# --- reproducibility ----------------------------------------------------------------------


def run_script(buf: RankPrioritizedReplay, steps: int, start: int) -> list[ReplayBatch]:
    """Interleaved add / sample / update, with TD errors that depend on what was sampled."""
    out = []
    for t in range(steps):
        add_n(buf, 1, start=start + t)
        b = buf.sample(8)
        out.append(b)
        buf.update_priorities(b.indices, np.sin(b.indices * 1.7 + t) + 0.01 * t)
    return out


def assert_same_batches(a: list[ReplayBatch], b: list[ReplayBatch]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.indices, y.indices)
        np.testing.assert_array_equal(x.weights, y.weights)
        for name in x.fields:
            np.testing.assert_array_equal(x.fields[name], y.fields[name])


def test_state_dict_round_trip_continues_identically() -> None:
    buf = make_buffer(20, seed=1, sort_every=3, beta_steps=50)
    run_script(buf, 27, start=0)  # full and wrapped, mid-way between re-sorts
    state = buf.state_dict()
    expected = run_script(buf, 30, start=100)  # also checks that state holds copies

    other = make_buffer(20, seed=999, sort_every=3, beta_steps=50)
    add_n(other, 7, start=500)  # unrelated contents, overwritten by the load
    other.load_state_dict(state)
    assert len(other) == 20 and other.beta == pytest.approx(state["sample_steps"] / 50 * 0.5 + 0.5)
    assert_same_batches(run_script(other, 30, start=100), expected)


def test_load_rejects_mismatched_buffer() -> None:
    state = make_buffer(20).state_dict()
    with pytest.raises(ValueError, match="capacity"):
        make_buffer(21).load_state_dict(state)
    other_fields = RankPrioritizedReplay(20, {"obs": ((3, 2), np.float32)}, np.random.default_rng())
    with pytest.raises(ValueError, match="fields"):
        other_fields.load_state_dict(state)


def test_same_seed_same_samples_different_seed_differs() -> None:
    a = run_script(make_buffer(30, seed=7), 40, start=0)
    b = run_script(make_buffer(30, seed=7), 40, start=0)
    c = run_script(make_buffer(30, seed=8), 40, start=0)
    assert_same_batches(a, b)
    assert any(not np.array_equal(x.indices, y.indices) for x, y in zip(a, c, strict=True))


def test_no_global_numpy_randomness() -> None:
    np.random.seed(0)  # noqa: NPY002  (the legacy global state is what is checked)
    before = np.random.get_state()[1].copy()  # noqa: NPY002
    run_script(make_buffer(10), 15, start=0)
    np.testing.assert_array_equal(np.random.get_state()[1], before)  # noqa: NPY002
