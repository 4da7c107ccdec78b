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
