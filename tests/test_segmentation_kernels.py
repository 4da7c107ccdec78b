"""The compiled per-frame path of the segmenter and the learner against its numpy and Python twins.

The kernels of :mod:`hhmm_gym.segmentation.kernels` and the caches beside
them (the signal ring, the Viterbi's parent links as an array, the learner's
stacked recent frames and its errors against the paths) must give what the
reference code gives: bitwise where the arithmetic is the same, and the same
choices where it is not; a cache dropped or out of step is built again.
"""

from __future__ import annotations

import numpy as np
import pytest

from agents import IncrementalHHMMLearner
from hhmm_gym import backend
from hhmm_gym.errors import BadFrameError
from hhmm_gym.learner import _MatchErrors, _mean_square, _RecentRows
from hhmm_gym.motion import paper_protocol, pose_features
from hhmm_gym.segmentation import OnlineSegmenter, SegmenterConfig, kernels
from hhmm_gym.segmentation.cycles import phase_signal
from hhmm_gym.segmentation.signal import speed, speed_between
from hhmm_gym.segmentation.viterbi import SwitchViterbi
from hhmm_gym.segmentation.windows import WindowDistanceStream


@pytest.fixture(scope="module")
def frames() -> np.ndarray:
    return pose_features(paper_protocol(0).slice(0, 900)).values


def _regimes(rng: np.random.Generator, n: int, D: int) -> np.ndarray:
    """Runs of noisy frames around changing means: a stream with boundaries in it."""
    parts = [rng.normal(rng.normal(0, 2, D), 0.3, (rng.integers(8, 40), D)) for _ in range(n)]
    return np.concatenate(parts)


# --------------------------------------------------------------------------- numpy's sums
def test_sums_are_numpys_bit_for_bit(rng: np.random.Generator) -> None:
    for n in [*range(0, 300), 1000, 1031, 4097, 9000]:
        a = rng.normal(size=n) * 10 ** rng.uniform(-3, 3, size=n)
        assert kernels.numpy_sum(a) == np.sum(a)
        if n:
            assert kernels._rms(a) == np.sqrt(np.mean(a * a))


def test_speed_of_a_whole_array_is_the_frame_by_frame_speed(rng: np.random.Generator) -> None:
    for T, D, half in [(1, 3, 2), (2, 59, 1), (7, 8, 5), (200, 59, 5), (90, 130, 3)]:
        x = np.cumsum(rng.normal(size=(T, D)), axis=0)
        ref = []
        for g in range(T):
            lo, hi = max(0, g - half), min(T - 1, g + half)
            ref.append(speed_between(x[hi], x[lo], hi - lo, 30.0))
        np.testing.assert_array_equal(speed(x, half, 30.0), ref)


def test_phase_signal_is_the_same_on_one_blas_thread(rng: np.random.Generator) -> None:
    x = np.cumsum(rng.normal(size=(400, 59)), axis=0)
    x -= x.mean(axis=0)
    _, _, vt = np.linalg.svd(x, full_matrices=False)
    v = vt[0] if vt[0][np.argmax(np.abs(vt[0]))] >= 0 else -vt[0]
    np.testing.assert_array_equal(phase_signal(x), x @ v)


# ------------------------------------------------------------------------ the frame checks
def test_within_is_the_numpy_check(rng: np.random.Generator) -> None:
    x = rng.normal(size=20)
    assert kernels.within(x, 5.0) == (np.abs(x).max() <= 5.0)
    for bad in (np.nan, np.inf, -np.inf, 5.5):
        y = x.copy()
        y[7] = bad
        assert not kernels.within(y, 5.0)
    assert kernels.within(np.full(3, 5.0), 5.0)


@pytest.mark.parametrize(
    ("value", "match"), [(np.nan, "contains NaN or inf"), (np.inf, "contains NaN or inf"), (1e6, "outside")]
)
def test_a_bad_frame_gets_the_same_message_on_the_quick_path(frames, value, match) -> None:
    """A float64 frame fails the quick check and then gets the message a list gets."""
    messages = []
    for as_list in (False, True):
        seg = OnlineSegmenter(rate=30.0)
        for x in frames[:40]:
            seg.push(x)
        bad = frames[40].copy()
        bad[3] = value
        with pytest.raises(BadFrameError, match=match) as err:
            seg.push(bad.tolist() if as_list else bad)
        messages.append(str(err.value))
        assert seg.n_frames == 40
    assert messages[0] == messages[1]


def test_act_checks_a_frame_it_was_not_given_to_observe(frames) -> None:
    lr = IncrementalHHMMLearner()
    for x in frames[:30]:
        lr.observe(x)
        lr.act(x)
    bad = frames[30].copy()
    bad[5] = np.nan
    messages = []
    for obs in (bad, bad.tolist()):
        with pytest.raises(ValueError, match="contains NaN or inf") as err:
            lr.act(obs)
        messages.append(str(err.value))
    assert messages[0] == messages[1]
    with pytest.raises(ValueError, match="outside"):
        lr.act(np.where(np.arange(59) == 2, 1e6, frames[30]))
    with pytest.raises(ValueError, match="features"):
        lr.act(frames[30][:-1])
    np.testing.assert_array_equal(lr.act(frames[29][::1].copy()), lr.act(list(frames[29])))


# ---------------------------------------------------------------------- the per-frame signal
@pytest.mark.parametrize(
    "settings",
    [{}, {"position_weight": 0.5, "direction_speed": None}, {"embed_dim": 3, "velocity_lag": 0.2}],
)
def test_compiled_signal_is_the_numpy_signal(frames, settings) -> None:
    segs, kept = {}, {}
    for name in backend.BACKENDS:
        with backend.use_backend(name):
            seg = OnlineSegmenter(rate=30.0, config=SegmenterConfig(**settings))
            out = []
            for i, x in enumerate(frames):
                out += seg.push(x)
                if i == 500:  # the signal and the speeds seen so far
                    smooth = seg._smooth.view(seg._smooth.start, seg._smooth.n).copy()
                    kept[name] = ([z.copy() for z in seg._zhist], smooth)
            segs[name] = [(s.start, s.end, s.idle, s.cut) for s in out + seg.flush()]
            assert (seg.__dict__.get("_signal_ring") is not None) == backend.compiled()
    for a, b in zip(kept["numba"][0], kept["numpy"][0], strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(kept["numba"][1], kept["numpy"][1])
    assert segs["numba"] == segs["numpy"]


def test_a_signal_ring_dropped_or_out_of_step_is_built_again(frames) -> None:
    ref = OnlineSegmenter(rate=30.0)
    want = [(s.start, s.end, s.cut) for x in frames for s in ref.push(x)]
    seg = OnlineSegmenter(rate=30.0)
    got = []
    for i, x in enumerate(frames):
        if i % 97 == 5:
            seg.__dict__.pop("_signal_ring", None)  # as after loading: the cache is not saved
        if i % 89 == 7:
            with backend.use_backend("numpy"):  # a frame the cache does not see
                got += [(s.start, s.end, s.cut) for s in seg.push(x)]
            continue
        got += [(s.start, s.end, s.cut) for s in seg.push(x)]
    assert got == want
    for a, b in zip(seg._zhist, ref._zhist, strict=True):
        np.testing.assert_array_equal(a, b)


def test_frame_signal_writes_what_numpy_computes(rng: np.random.Generator) -> None:
    D, lag, m, half, rate = 7, 2, 3, 2, 30.0
    X = rng.normal(size=(30, D))
    L = (m - 1) * lag + 1
    for weight, s0 in ((0.0, 0.05), (0.7, 0.0)):
        Z = D * (2 if weight else 1)
        ring, zs = np.zeros((L, Z)), []
        scales = np.array([rate / lag, s0, weight, rate])
        lags = np.array([lag, lag, m, half], dtype=np.int64)
        for f in range(len(X)):
            z, y = np.empty(Z), np.full(m * Z, -1.0)
            x_lag, x_lo = X[max(0, f - lag)], X[max(0, f - 2 * half)]
            s = kernels.frame_signal(X[f], x_lag, x_lo, ring, scales, lags, f, z, y)
            v = (X[f] - X[f - lag]) * (rate / lag) if f >= lag else np.zeros(D)
            if s0:
                v = v / (np.sqrt(np.mean(v * v, axis=-1, keepdims=True)) + s0)
            want = np.concatenate([weight * X[f], v]) if weight else v
            np.testing.assert_array_equal(z, want)
            zs.append(want)
            if f >= lag + (m - 1) * lag:
                np.testing.assert_array_equal(y, np.concatenate([zs[f - j * lag] for j in range(m)]))
            g = f - half
            if g >= 0:
                lo = max(0, g - half)
                assert s == speed_between(X[f], X[lo], f - lo, rate)


# ------------------------------------------------------------------------ the online Viterbi
def _distances(rng: np.random.Generator, W: int = 5, H: int = 20) -> list[tuple[int, np.ndarray]]:
    ws = WindowDistanceStream(3, W, H, 1.0)
    out = [ws.push(v) for v in _regimes(rng, 12, 3)]
    return [(f, d) for f, d in out if f >= 0]


def _state(v: SwitchViterbi) -> tuple:
    return (v.t, v._root, v._first, v._cost.tolist(), v._tau.tolist(), dict(v._parent), v.forced)


@pytest.mark.parametrize(("switch_cost", "max_pending"), [(0.05, None), (0.3, 25), (1.0, 21), (3.0, 21)])
def test_compiled_viterbi_is_the_reference_step_by_step(rng, switch_cost, max_pending) -> None:
    """Same settled boundaries, costs, paths and open node every step, forced boundaries included."""
    stream = _distances(rng)
    runs = {}
    for name in backend.BACKENDS:
        with backend.use_backend(name):
            v = SwitchViterbi(switch_cost, 20, max_pending)
            runs[name] = [(v.step(f, d), _state(v), v.earliest_open()) for f, d in stream]
            runs[name].append((v.finish(), v.settled, v.settle_delays))
            assert (v.__dict__.get("_link_array") is not None) == backend.compiled()  # the kernel ran
    assert runs["numba"] == runs["numpy"]
    if max_pending is not None:
        assert runs["numba"][-2][1][-1] > 0  # boundaries were forced: that branch was walked


def test_parent_links_dropped_or_replaced_are_built_again(rng: np.random.Generator) -> None:
    stream = _distances(rng)
    with backend.use_backend("numpy"):
        ref = SwitchViterbi(0.3, 20, 25)
        want = [(ref.step(f, d), ref.earliest_open()) for f, d in stream]
    v = SwitchViterbi(0.3, 20, 25)
    got = []
    for i, (f, d) in enumerate(stream):
        if i % 37 == 3:
            v.__dict__.pop("_link_array", None)  # as after loading
        if i % 41 == 9:
            v._parent = dict(v._parent)  # another dict: the array is not its twin any more
        got.append((v.step(f, d), v.earliest_open()))
    assert got == want
    assert _state(v) == _state(ref)


def test_viterbi_step_refuses_no_input_the_reference_refuses(rng: np.random.Generator) -> None:
    v = SwitchViterbi(0.3, 20)
    (f0, d0), (f1, d1) = _distances(rng)[:2]
    v.step(f0, d0)
    with pytest.raises(ValueError, match="expected time"):
        v.step(f1 + 5, d1)
    with pytest.raises(ValueError):
        v.step(f1, d1[:-1])  # one distance short: the live states do not add up
    assert v.t == f0 + len(d0) - 1


def test_window_push_leaves_everything_alone_for_a_wrong_output(rng: np.random.Generator) -> None:
    B, D = 9, 3
    bufs = [np.zeros((B, D)), np.zeros((B, B)), np.zeros(B), np.zeros(B)]
    before = [b.copy() for b in bufs]
    assert kernels.window_push(rng.normal(size=D), *bufs, 6, 4, 5, 1.0, np.empty(2)) == -2
    for a, b in zip(bufs, before, strict=True):
        np.testing.assert_array_equal(a, b)


# ------------------------------------------------------------------- the learner's arithmetic
def test_mean_squares_are_the_numpy_ones(rng: np.random.Generator) -> None:
    x, a, b, c = rng.normal(size=(4, 59))
    got = kernels.mean_squares(x, a, b, c)
    np.testing.assert_allclose(got, [_mean_square(p - x) for p in (a, b, c)], rtol=1e-14)


def test_predict_pose_is_the_numpy_arithmetic(rng: np.random.Generator) -> None:
    D = 6
    x, before = rng.normal(size=(2, D))
    tr, tn = rng.normal(size=(9, D)), rng.normal(size=(5, D))
    for steady in (False, True):
        for horizon in (1, 3):
            vel = (x - before) / 2 * horizon if steady else np.zeros_like(x)
            cases = {0: x + vel, 1: x + 0.5 * ((tr[4] - tr[2]) + vel)}
            cases[2] = x + 0.5 * (((tr[8] - tr[2]) + (tn[3] - tn[0])) + vel)
            for mode, want in cases.items():
                pred, velocity = np.empty(D), np.empty(D)
                to = 8 if mode == 2 else 4
                kernels.predict_pose(
                    x, before, steady, float(horizon), tr, to, 2, tn, 3, 0, mode, pred, velocity
                )
                np.testing.assert_array_equal(pred, want)
                np.testing.assert_array_equal(velocity, x + vel)


def test_window_match_kept_from_frame_to_frame_is_the_whole_match(rng: np.random.Generator) -> None:
    """The errors kept row by row give the path and phase the whole-window kernel and numpy give."""
    D, w = 6, 5
    paths = [np.cumsum(rng.normal(size=(L, D)), axis=0) for L in (2, 3, 7, 30)]
    paths.append(paths[3].copy())  # a tie between paths: the first one wins
    paths.append(np.repeat(paths[2][3:4], 12, axis=0))  # and ties between the phases of one path
    cat = np.concatenate(paths)
    offsets = np.cumsum([0] + [len(p) for p in paths])
    errors = _MatchErrors(w, len(cat))
    X = np.cumsum(rng.normal(size=(80, D)), axis=0)
    X[40:48] = paths[2][3]  # the body holds still where a path does: tied windows
    recent: list[np.ndarray] = []
    rows = None
    for t, x in enumerate(X):
        recent = [*recent, x][-(w + 1) :]
        if rows is None or t % 23 == 0:
            rows = _RecentRows(recent, w)  # a new stack: every row worked out again
        else:
            rows.add(x)
        if t % 5 == 4:
            continue  # no act() on this frame: the next one catches up
        R = rows.rows[w - rows.count :]
        np.testing.assert_array_equal(R, np.stack(recent[-w:]))
        if rows.count < 2:
            continue
        shift, fill_from = errors.plan(rows)
        got = kernels.window_match(errors.errors, rows.rows, rows.count, shift, fill_from, cat, offsets)
        p, k, _ = kernels.best_window_match(R, cat, offsets)
        assert got == (p, k)
        with backend.use_backend("numpy"):
            d = []
            for tr in paths:
                n = min(len(R), len(tr))
                win = np.lib.stride_tricks.sliding_window_view(tr, n, axis=0)
                d.append(np.mean((np.swapaxes(win, 1, 2) - R[-n:][None]) ** 2, axis=(1, 2)))
            best = min(range(len(paths)), key=lambda i: d[i].min())
            assert (best, int(np.argmin(d[best])) + min(len(R), len(paths[best])) - 1) == got


def test_learner_caches_dropped_every_few_frames_change_nothing(frames) -> None:
    """Predictions and their scores are bitwise the same when the caches must be built again."""
    out = []
    for drop in (False, True):
        lr = IncrementalHHMMLearner()
        preds = []
        for i, x in enumerate(frames):
            if drop and i % 7 == 3:
                for obj, cache in (
                    (lr, "_rows_cache"),
                    (lr.segmenter, "_signal_ring"),
                    (lr.segmenter._viterbi, "_link_array"),
                ):
                    if obj is not None:
                        obj.__dict__.pop(cache, None)
                if lr.segmenter._windows is not None:
                    lr.segmenter._windows.__dict__.pop("_buffers_seen", None)
            lr.observe(x)
            if drop and i % 11 == 5:
                continue  # act() skipped: the stacked frames and the errors catch up later
            preds.append(lr.act(x))
        assert lr.__dict__.get("_rows_cache") is not None and lr._match[4].rows is not None
        lr.flush()
        out.append((np.array(preds), dict(lr.prediction), [(s["start"], s["end"]) for s in lr.segments]))
    (a, pa, sa), (b, pb, sb) = out
    assert sa == sb and lr.library.n_primitives >= 2
    keep = np.array([i % 11 != 5 for i in range(len(frames))])
    np.testing.assert_array_equal(a[keep], b)
    assert pa["n"] > pb["n"]  # the skipped frames were not scored
