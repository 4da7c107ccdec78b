"""The HMM core's fast paths against the code they replace: the compiled Baum-Welch loop
(hhmm_gym.hmm.fit_kernels) and the column-wise interpolation of mean paths.

``GaussianHMM.fit`` with the compiled backend runs every iteration in one
compiled call; the Python loop (the compiled E-step, then ``_maximise``)
stays the reference. They must agree to rounding (1e-8 after 15 iterations; the compiled
loop may vectorise sums in another order): the learner's decisions
(acceptance thresholds, clusters, merges) follow from these numbers.
"""

from __future__ import annotations

import numpy as np
import pytest

from hhmm_gym import backend
from hhmm_gym.hmm import GaussianHMM, fit_kernels
from hhmm_gym.hmm.gaussian import _LEARNED

TOL = {"rtol": 1e-8, "atol": 1e-9}  # after up to 15 iterations, which carry rounding along


def _same(got: GaussianHMM, ref: GaussianHMM) -> None:
    assert got.n_iter_ == ref.n_iter_ and got.converged_ == ref.converged_
    np.testing.assert_allclose(got.history_, ref.history_, **TOL)
    for a in _LEARNED:
        np.testing.assert_allclose(getattr(got, a), getattr(ref, a), **TOL)


def _fit_both(seqs: list[np.ndarray], monkeypatch: pytest.MonkeyPatch, preset=None, **kw):
    with backend.use_backend("numba"):
        got = GaussianHMM(**kw)
        if preset:
            preset(got)
        got.fit(seqs)
        ref = GaussianHMM(**kw)
        if preset:
            preset(ref)
        with monkeypatch.context() as mp:
            mp.setattr(GaussianHMM, "_fit_compiled", GaussianHMM._fit_loop)  # the Python loop
            ref.fit(seqs)
    return got, ref


def _walks(rng: np.random.Generator, n: int, K: int, lo: int, hi: int) -> list[np.ndarray]:
    """Random-walk sequences (smooth, like joint angles) of lengths in [lo, hi)."""
    return [np.cumsum(rng.normal(size=(int(rng.integers(lo, hi)), K)), 0) * 0.1 for _ in range(n)]


@pytest.mark.parametrize("seed", range(12))
def test_compiled_fit_is_the_python_loop(seed: int, monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(seed)
    N = int(rng.integers(2, 9))
    K = int(rng.integers(1, 130))
    seqs = _walks(rng, int(rng.integers(1, 14)), K, N + 1, 90)
    kw = {"n_states": N, "min_covar": 0.0036, "n_iter": 15, "max_jump": 1 + seed % 2}
    got, ref = _fit_both(seqs, monkeypatch, **kw)
    _same(got, ref)
    with backend.use_backend("numpy"):  # and the numpy reference of the E-step
        want = GaussianHMM(**kw).fit(seqs)
    _same(got, want)


@pytest.mark.parametrize("params", ["mc", "t", "st", "c"])
def test_only_the_named_parameters_are_trained(params: str, monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(3)
    seqs = _walks(rng, 5, 4, 12, 40)
    got, ref = _fit_both(seqs, monkeypatch, n_states=3, n_iter=6, params=params)
    init = GaussianHMM(3)
    init._init_params(seqs)
    _same(got, ref)
    for a, flag in zip(_LEARNED, "stmc", strict=True):
        if flag not in params:
            np.testing.assert_array_equal(getattr(got, a), getattr(init, a))


def test_ergodic_preset_model(monkeypatch: pytest.MonkeyPatch) -> None:
    """An ergodic model initialised by k-means trains the same way on both paths."""
    rng = np.random.default_rng(5)
    seqs = _walks(rng, 4, 3, 20, 60)
    got, ref = _fit_both(seqs, monkeypatch, n_states=4, topology="ergodic", n_iter=10, random_state=0)
    _same(got, ref)


def test_even_split_matches_numpy_including_sequences_shorter_than_the_model() -> None:
    rng = np.random.default_rng(1)
    for N in (1, 2, 5, 8):
        seqs = [rng.normal(size=(T, 6)) for T in (1, 2, 3, 7, 40)]  # T < N leaves states to fill in
        m = GaussianHMM(N, topology="left-right", max_jump=N)  # any length can be fitted
        with backend.use_backend("numba"):
            got = m._even_split_sums(seqs)
        with backend.use_backend("numpy"):
            want = m._even_split_sums(seqs)
        for g, w in zip(got, want, strict=True):
            np.testing.assert_array_equal(g, w)
        assert got[2].sum() >= sum(len(s) for s in seqs)  # every frame counted once, plus fill-ins


@pytest.mark.parametrize("n", [0, 1, 7, 8, 9, 16, 127, 128, 129, 255, 256, 1000, 4097])
def test_pairwise_sum_is_numpys(n: int) -> None:
    a = np.random.default_rng(n).normal(size=n) * 10.0 ** np.random.default_rng(n + 1).integers(-8, 8, n)
    assert fit_kernels._np_sum(a) == np.sum(a)


def test_zero_probability_raises_the_same_on_both_paths(monkeypatch: pytest.MonkeyPatch) -> None:
    """A sequence of zero probability under the preset model: the same error, count and parameters."""
    seqs = [np.zeros((6, 1)), np.full((6, 1), 1e5)]  # the second underflows under variances of 1e-300

    def preset(m: GaussianHMM) -> None:
        m.startprob_, m.transmat_ = np.array([1.0, 0.0]), np.array([[0.5, 0.5], [0.0, 1.0]])
        m.means_, m.covars_ = np.zeros((2, 1)), np.full((2, 1), 1e-300)

    out = []
    for compiled in (True, False):
        m = GaussianHMM(2, min_covar=1e-300, n_iter=5, init_params="")
        preset(m)
        with backend.use_backend("numba"), monkeypatch.context() as mp:
            if not compiled:
                mp.setattr(GaussianHMM, "_fit_compiled", GaussianHMM._fit_loop)  # the Python loop
            with pytest.raises(ValueError, match="sequence 1 has zero probability"):
                m.fit(seqs)
        out.append((m.n_iter_, m.history_, m.means_.copy()))
    assert out[0][:2] == out[1][:2] == (0, [])
    np.testing.assert_array_equal(out[0][2], out[1][2])


def test_overflowing_frames_are_refused_not_marked_valid() -> None:
    """Frames so large that their squares overflow give inf variances: refused, never a model."""
    x = np.full((6, 2), 1e200)
    x[::2] *= -1
    with backend.use_backend("numba"), pytest.raises(ValueError, match="NaN or inf"):
        GaussianHMM(2).fit([x])


@pytest.mark.parametrize("n_states", [1, 2, 5, 8])
def test_mean_path_interpolates_every_column_as_np_interp(n_states: int) -> None:
    from hhmm_gym.hmm.trajectory import _interp_columns

    rng = np.random.default_rng(n_states)
    for n in (1, 2, 17, 90):
        dur = rng.uniform(1, 10, n_states)
        edges = np.concatenate([[0.0], np.cumsum(dur)]) / dur.sum() * n
        centres, t = 0.5 * (edges[:-1] + edges[1:]), np.arange(n) + 0.5
        M = rng.normal(size=(n_states, 7))
        want = np.stack([np.interp(t, centres, M[:, k]) for k in range(7)], axis=1)
        np.testing.assert_array_equal(_interp_columns(t, centres, M), want)


def test_warm_up_compiles_every_kernel_the_learner_calls() -> None:
    """After ``backend.warm_up`` nothing compiles while the learner watches (a compile stalls the
    stream for seconds): every signature a whole paper-protocol run uses was made beforehand."""
    from envs.sources import load_source
    from hhmm_gym import IncrementalHHMMLearner
    from hhmm_gym.hmm import kernels as hmm_kernels
    from hhmm_gym.motion import pose_features
    from hhmm_gym.segmentation import kernels as segmentation_kernels

    def signatures() -> dict[str, set[str]]:
        out = {}
        for mod in (hmm_kernels, fit_kernels, segmentation_kernels):
            for name in dir(mod):
                f = getattr(mod, name)
                if hasattr(f, "signatures"):
                    out[f"{mod.__name__}.{name}"] = set(map(str, f.signatures))
        return out

    F = pose_features(load_source("synthetic", "paper", seed=0)).values
    with backend.use_backend("numba"):
        backend.warm_up()
        before = signatures()
        lr = IncrementalHHMMLearner()
        for f in F:
            lr.observe(f)
            lr.act(f)
        lr.flush()
        after = signatures()
    assert lr.library.n_primitives >= 6
    new = {k: v - before.get(k, set()) for k, v in after.items() if v - before.get(k, set())}
    assert not new, f"compiled during the run: {sorted(new)}"
