"""The incremental window distances and the online Viterbi against direct computations."""

import numpy as np
import pytest

from hhmm_gym.segmentation.viterbi import SwitchViterbi, switch_viterbi_offline
from hhmm_gym.segmentation.windows import WindowDistanceStream, window_distance_band


def dense_distances(y, W, sigma):
    """d(s, t) for all pairs, straight from the definition (O(T^2 W^2))."""
    T = len(y)
    K = np.exp(-((y[:, None, :] - y[None, :, :]) ** 2).sum(-1) / (4 * sigma**2))
    d = np.full((T, T), np.nan)
    for s in range(W - 1, T):
        for t in range(W - 1, T):
            ss = K[s - W + 1 : s + 1, s - W + 1 : s + 1].sum()
            tt = K[t - W + 1 : t + 1, t - W + 1 : t + 1].sum()
            st = K[s - W + 1 : s + 1, t - W + 1 : t + 1].sum()
            d[s, t] = (ss + tt - 2 * st) / W**2
    return d


def test_band_and_stream_match_the_definition(rng):
    T, D, W, H, sigma = 70, 3, 5, 12, 0.8
    y = np.cumsum(rng.normal(0, 0.3, (T, D)), axis=0)
    dense = dense_distances(y, W, sigma)
    band = window_distance_band(y, W, H, sigma)
    stream = WindowDistanceStream(D, W, H, sigma)
    for t in range(T):
        first, d = stream.push(y[t])
        if t < W - 1:
            assert first == -1
            continue
        assert first == max(W - 1, t - H)
        ref = dense[first : t + 1, t]
        np.testing.assert_allclose(d, ref, atol=1e-12)
        np.testing.assert_allclose(band[t, t - np.arange(first, t + 1)], ref, atol=1e-12)


def test_stream_has_no_drift_over_many_laps(rng):
    D, W, H, sigma = 4, 6, 10, 1.0
    y = rng.normal(0, 1, (2000, D))
    stream = WindowDistanceStream(D, W, H, sigma)
    for t in range(len(y)):
        first, d = stream.push(y[t])
    ref = dense_distances(y[-(H + W) :], W, sigma)
    np.testing.assert_allclose(d, ref[W - 1 :, -1], atol=1e-12)


def test_distances_are_zero_for_identical_windows_and_bounded():
    y = np.tile(np.arange(4.0)[:, None], (10, 2))  # a period-4 signal
    band = window_distance_band(y, 4, 8, 0.5)
    ok = ~np.isnan(band)
    assert np.all(band[ok] >= 0) and np.all(band[ok] <= 2 + 1e-12)
    np.testing.assert_allclose(band[10:, 4], 0.0, atol=1e-12)  # one period back: the same density


def test_planted_change_gives_one_boundary(rng):
    y = np.concatenate([rng.normal(0, 0.1, (60, 2)), rng.normal(3, 0.1, (60, 2))])
    W = 6
    band = window_distance_band(y, W, 100, 0.3)
    starts = switch_viterbi_offline(band, switch_cost=3.0)
    assert len(starts) == 1
    assert 60 <= starts[0] <= 60 + W  # a window ending here first holds the new regime
    # A state lives at most H frames: a regime longer than the horizon is split.
    assert len(switch_viterbi_offline(window_distance_band(y, W, 40, 0.3), switch_cost=3.0)) > 1


def _online(band, C, H, max_pending=None):
    v = SwitchViterbi(C, H, max_pending)
    out = []
    for t in range(band.shape[0]):
        if np.isnan(band[t, 0]):
            continue
        first = max(int(np.flatnonzero(~np.isnan(band[:, 0]))[0]), t - H)
        out += v.step(first, band[t, t - np.arange(first, t + 1)])
    return out + v.finish(), v


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_online_settlement_equals_backtracking(seed):
    rng = np.random.default_rng(seed)
    means = rng.normal(0, 2, (8, 3))
    y = np.concatenate(
        [rng.normal(means[rng.integers(8)], 0.3, (int(rng.integers(10, 40)), 3)) for _ in range(15)]
    )
    band = window_distance_band(y, 5, 30, 0.6)
    for C in (0.5, 2.0, 6.0):
        online, v = _online(band, C, 30)
        assert online == switch_viterbi_offline(band, C)
        assert v.forced == 0
        assert all(d >= 0 for d in v.settle_delays)


def test_forced_commit_keeps_boundaries_ordered(rng):
    means = rng.normal(0, 2, (5, 3))
    y = np.concatenate([rng.normal(means[i % 5], 0.5, (25, 3)) for i in range(20)])
    band = window_distance_band(y, 5, 30, 0.6)
    online, v = _online(band, 1.0, 30, max_pending=31)
    assert v.forced > 0
    assert online == sorted(set(online))
    assert len(v._parent) <= 31 + 30 + 2  # bounded pending path memory
