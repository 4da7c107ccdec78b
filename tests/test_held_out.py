"""Held-out acceptance scores by downdating (LibraryConfig.held_out = "downdate").

A primitive's acceptance threshold is set on held-out scores: each
exemplar scored by a model that never saw it. ``"refit"`` trains one model
per fold; ``"downdate"`` re-estimates the primitive's own model without the
fold in one M-step (GaussianHMM.held_out_log_likelihood).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hhmm_gym import IncrementalHHMMLearner, backend
from hhmm_gym.hmm import GaussianHMM
from hhmm_gym.primitives import LibraryConfig, PrimitiveLibrary

ROOT = Path(__file__).resolve().parents[1]


def _repetitions(rng: np.random.Generator, n: int, K: int = 6) -> list[np.ndarray]:
    """Noisy repetitions of one movement (a smooth path, varied in speed and amplitude)."""
    out = []
    for _ in range(n):
        T = int(rng.integers(30, 50))
        s = np.linspace(0, 1, T)[:, None]
        path = np.sin(np.pi * s * np.arange(1, K + 1)) * rng.uniform(0.8, 1.2)
        out.append(path + rng.normal(scale=0.05, size=(T, K)))
    return out


@pytest.mark.parametrize("name", ["numba", "numpy"])
def test_downdate_is_one_m_step_from_the_other_folds_posteriors(name: str) -> None:
    """The definition, by hand: E-step statistics of the other folds only, one M-step, score the fold."""
    rng = np.random.default_rng(0)
    seqs = _repetitions(rng, 9)
    folds = np.arange(9) % 4
    with backend.use_backend(name):
        m = GaussianHMM(5, min_covar=1e-3, n_iter=8).fit(seqs)
        got = m.held_out_log_likelihood(seqs, folds)
        want = np.empty(9)
        for f in range(4):
            idx = np.flatnonzero(folds == f)
            rest = [s for s, k in zip(seqs, folds, strict=True) if k != f]
            fold_model = m._copy()
            fold_model._maximise(fold_model._accumulate(rest))
            want[idx] = fold_model.log_likelihood([seqs[i] for i in idx])
    np.testing.assert_allclose(got, want, rtol=1e-9)
    assert m.means_ is not None and np.isfinite(got).all()


def test_held_out_scores_are_below_in_sample_and_near_refitting() -> None:
    """What held-out scores are for: below the model's in-sample scores of the same segments, and
    close to training a model per fold (the slower way)."""
    rng = np.random.default_rng(1)
    seqs = _repetitions(rng, 10, K=40)
    lengths = np.array([len(s) for s in seqs])
    out = {}
    for how in ("downdate", "refit"):
        lib = PrimitiveLibrary(rate=30.0, config=LibraryConfig(held_out=how))
        model = lib._primitive_hmm(seqs).fit(seqs)
        out[how] = lib._held_out(seqs, model)
    inside = model.log_likelihood(seqs) / lengths
    assert np.mean(out["downdate"] < inside) >= 0.9
    gap = np.mean(inside) - np.mean(out["refit"])
    assert gap > 0.1
    # the threshold is mean - accept_sigmas x sd: both within a fraction of what refitting gives
    assert abs(np.mean(out["downdate"]) - np.mean(out["refit"])) < 0.25 * gap
    assert abs(np.std(out["downdate"]) - np.std(out["refit"])) < 0.1 * np.std(out["refit"])


def test_folds_must_name_every_sequence() -> None:
    rng = np.random.default_rng(2)
    seqs = _repetitions(rng, 4)
    m = GaussianHMM(3).fit(seqs)
    with pytest.raises(ValueError, match="one entry per sequence"):
        m.held_out_log_likelihood(seqs, np.array([0, 1]))


def test_the_setting_is_checked_and_refit_by_default() -> None:
    lr = IncrementalHHMMLearner.load(ROOT / "policies" / "tracking_fixed" / "learner.npz")
    assert lr.config.library.held_out == "refit"  # a file from before the setting: as it ran
    assert LibraryConfig().held_out == "refit"
    with pytest.raises(ValueError, match="held_out"):
        LibraryConfig(held_out="loo")


# ---------------------------------------------------------------- refitting, every fold in one call
def _fold_by_fold(m: GaussianHMM, seqs: list[np.ndarray], folds: np.ndarray) -> np.ndarray:
    """The definition: a new model of m's settings fitted on the other folds, scoring the fold."""
    out = np.empty(len(seqs))
    for f in np.unique(folds):
        rest = [s for s, k in zip(seqs, folds, strict=True) if k != f]
        fitted = GaussianHMM(m.n_states, min_covar=m.min_covar, n_iter=m.n_iter, tol=m.tol).fit(rest)
        idx = np.flatnonzero(folds == f)
        out[idx] = fitted.log_likelihood([seqs[i] for i in idx])
    return out


@pytest.mark.parametrize(("n", "n_folds", "n_states"), [(9, 5, 5), (4, 4, 3), (12, 3, 8)])
def test_compiled_cross_validation_is_the_fits_one_by_one_bit_for_bit(
    n: int, n_folds: int, n_states: int
) -> None:
    """Training every fold in one compiled call (the library's refit held-out scores) gives the
    numbers of fitting a model per fold exactly: the learner's decisions compare these scores."""
    rng = np.random.default_rng(n)
    seqs = _repetitions(rng, n, K=12)
    folds = np.arange(n) % n_folds
    m = GaussianHMM(n_states, min_covar=1e-3, n_iter=10)
    with backend.use_backend("numba"):
        got = m.cross_validated_log_likelihood(seqs, folds)
        want = _fold_by_fold(m, seqs, folds)
    np.testing.assert_array_equal(got, want)
    assert m.means_ is None  # the model's own parameters are not touched
    with backend.use_backend("numpy"):  # the reference loops: the same maths
        np.testing.assert_allclose(m.cross_validated_log_likelihood(seqs, folds), want, rtol=1e-9)


def test_the_compiled_call_is_the_one_taken_and_holds_for_other_shapes(monkeypatch) -> None:
    """The fits one by one give the same numbers, so a test of equality alone would pass if the
    compiled call were never made: count its calls. Also a left-right model that may skip a state
    (``max_jump=2``) and fold labels that are not 0..F-1."""
    from hhmm_gym.hmm import fit_kernels

    calls = []
    kernel = fit_kernels.diag_lr_fit_folds
    monkeypatch.setattr(fit_kernels, "diag_lr_fit_folds", lambda *a: calls.append(1) or kernel(*a))
    rng = np.random.default_rng(7)
    seqs = _repetitions(rng, 8, K=10)
    folds = np.array([5, 2, 9, 5, 2, 9, 5, 2])
    for max_jump in (1, 2):
        m = GaussianHMM(5, max_jump=max_jump, min_covar=1e-3, n_iter=6)
        with backend.use_backend("numba"):
            got = m.cross_validated_log_likelihood(seqs, folds)
        want = np.empty(8)
        for f in (2, 5, 9):
            fitted = GaussianHMM(5, max_jump=max_jump, min_covar=1e-3, n_iter=6)
            fitted.fit([s for s, k in zip(seqs, folds, strict=True) if k != f])
            idx = np.flatnonzero(folds == f)
            want[idx] = fitted.log_likelihood([seqs[i] for i in idx])
        np.testing.assert_array_equal(got, want)
    assert len(calls) == 2
    calls.clear()
    GaussianHMM(5, params="mc").cross_validated_log_likelihood(seqs, folds)  # other settings: one by one
    assert calls == []


def test_a_fold_that_cannot_be_fitted_fails_as_fit_does() -> None:
    """Frames so large their squares overflow: the compiled call hands over to the fits one by
    one, so the error is fit's own (not a NaN score)."""
    rng = np.random.default_rng(8)
    seqs = [s * 1e160 for s in _repetitions(rng, 6, K=4)]
    m = GaussianHMM(3, min_covar=1e-3, n_iter=5)
    with pytest.raises(ValueError) as by_fit:
        m._fresh().fit(seqs[1:])
    with backend.use_backend("numba"), pytest.raises(ValueError) as by_folds:
        m.cross_validated_log_likelihood(seqs, np.arange(6) % 3)
    assert str(by_folds.value) == str(by_fit.value)


def test_the_library_scores_refit_folds_as_fits_one_by_one() -> None:
    """``LibraryConfig.held_out="refit"``: a primitive's held-out scores are its folds' fits."""
    rng = np.random.default_rng(5)
    seqs = _repetitions(rng, 11, K=20)
    lib = PrimitiveLibrary(rate=30.0, config=LibraryConfig())
    lengths = np.array([len(s) for s in seqs])
    folds = np.arange(11) % lib.config.held_out_folds
    with backend.use_backend("numba"):
        want = _fold_by_fold(lib._primitive_hmm(seqs), seqs, folds) / lengths
        np.testing.assert_array_equal(lib.held_out_scores(seqs), want)


def test_cross_validation_refuses_what_it_cannot_do() -> None:
    rng = np.random.default_rng(3)
    seqs = _repetitions(rng, 4)
    m = GaussianHMM(3)
    with pytest.raises(ValueError, match="one entry per sequence"):
        m.cross_validated_log_likelihood(seqs, np.array([0, 1]))
    with pytest.raises(ValueError, match="at least two folds"):
        m.cross_validated_log_likelihood(seqs, np.zeros(4, dtype=int))
    short = [*seqs[:3], seqs[3][:2]]  # a 3-state left-right model needs 3 frames
    for name in ("numba", "numpy"):
        with backend.use_backend(name), pytest.raises(ValueError, match="fewer than the 3"):
            m.cross_validated_log_likelihood(short, np.arange(4) % 2)


@pytest.mark.parametrize("model", ["gmm-hmm", "fhmm"])
def test_other_primitive_models_cross_validate_by_fresh_fits(model: str) -> None:
    """The generic cross-validation (BaseHMM) fits, per fold, a new model of the primitive's own
    settings: the same scores as building one for each fold from the library's settings."""
    from hhmm_gym.hmm.base import PRIMITIVE_MODELS

    rng = np.random.default_rng(9)
    seqs = _repetitions(rng, 7, K=6)
    lib = PrimitiveLibrary(rate=30.0, config=LibraryConfig(model=model, n_iter=4))
    proto = lib._primitive_hmm(seqs)
    fresh = proto._fresh()
    assert type(fresh) is type(proto) and fresh is not proto and vars(fresh) == vars(proto)
    folds = np.arange(7) % lib.config.held_out_folds
    want = np.empty(7)
    for f in np.unique(folds):
        m = PRIMITIVE_MODELS[model].for_primitive(lib.config, proto.n_states)
        m.fit([s for s, k in zip(seqs, folds, strict=True) if k != f])
        idx = np.flatnonzero(folds == f)
        want[idx] = m.log_likelihood([seqs[i] for i in idx])
    lengths = np.array([len(s) for s in seqs])
    np.testing.assert_array_equal(lib.held_out_scores(seqs), want / lengths)
