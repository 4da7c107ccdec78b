"""Sampled motion of a primitive: a new repetition, drawn from its HMM and the repetitions it was trained on.

The mean path (:meth:`PrimitiveLibrary.trajectory`) is the same path every
time. A sampled repetition varies as real repetitions do:

1. **Durations** from the primitive's left-right HMM: each state is held a
   geometric number of frames with parameter ``1 - a_ii``
   (:func:`~hhmm_gym.hmm.trajectory.sample_durations`).
2. **Poses** from the repetitions' own variation. Each stored exemplar is
   aligned to the primitive's states (Viterbi), giving its own state means,
   an (N, K) "key-pose sequence". A new repetition's state means are drawn
   from the Gaussian those sequences define, in the span of their deviations
   from their mean: ``mean_e m_e + scale * sum_e w_e (m_e - mean_e m_e) / sqrt(E - 1)``,
   ``w ~ N(0, I_E)`` (probabilistic PCA of the repetitions, with every
   component kept). One draw for the whole repetition: joints that move
   together in the repetitions move together in the sample, and the offsets
   are correlated in time as a real repetition's are.
3. The path through the drawn state means, linearly interpolated between
   state centres and smoothed by a Gaussian of a quarter of the *expected*
   shortest state (so a short draw does not make a corner).
4. **Detail**: what a key-pose path leaves out of a real repetition (each
   exemplar minus the path through its own aligned state means, held for
   its own state durations) is, per feature, a zero-mean signal with a
   standard deviation and a lag-one autocorrelation rho. A sampled
   repetition adds smooth Gaussian noise with both: white noise filtered by
   a Gaussian of ``s = sqrt(-1 / (4 ln rho))`` frames (whose autocorrelation
   at lag one is rho), rescaled to the standard deviation. Smoothed noise,
   not an AR(1) process of the same rho, which would be as rough as raw
   sensor noise.

5. **Range**: the whole is stretched per feature about its mean by one gain
   per primitive, the one that takes the mean range of its draws (measured
   on 256 draws of a generator of its own) to the repetitions' mean range,
   in [1, 3] (the "global variance" restoration of HMM speech synthesis:
   averaging and smoothing key poses takes a movement's extremes away). The
   same gain for every draw, so a sample narrower or wider than the average
   stays so. A draw's range varies from column to column by a fifth to a
   half of its mean (its length and detail are drawn): a gain measured on
   32 draws was 3% off per column on average on the synthetic primitives.

``scale=0`` keeps only the sampled timing and detail; ``restore=False`` leaves
the range as drawn; ``detail=False`` leaves the detail out. A primitive with
one exemplar has no spread to draw from: its samples vary in timing only.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..hmm.recursions import viterbi
from ..hmm.trajectory import (
    _interp_columns,
    finite_durations,
    path_through,
    sample_durations,
    stretch,
)

#: Draws that the range gain of a primitive is measured on, and the largest gain.
GAIN_DRAWS = 256
MAX_GAIN = 3.0


@dataclass(frozen=True)
class RepetitionModel:
    """What a sampled repetition of one primitive is drawn from (model space).

    Attributes
    ----------
    means : ndarray, shape (N, K + C)
        The exemplars' mean aligned state means (of the columns the model
        holds, then of any carried ones; the HMM's means for a state none visits).
    deviations : ndarray, shape (E, N, K + C)
        Each exemplar's aligned state means minus their mean over the exemplars that
        visit the state (zero for a state an exemplar does not visit).
    transmat : ndarray, shape (N, N)
    expected : ndarray, shape (N,)
        Expected frames per state (the absorbing last state: the mean of the others).
    frames : int
        Mean exemplar length, the repetition's expected length.
    target_range : ndarray, shape (K + C,)
        Mean range (max - min) of each column over the exemplars (0 for carried columns).
    range_gain : ndarray, shape (K + C,)
        The gain, in [1, 3], that takes the mean range of unstretched draws (detail
        included) to ``target_range`` (1 for carried columns).
    detail_sd : ndarray, shape (K + C,)
        Standard deviation of the exemplars about their own key-pose paths (0 for carried columns).
    detail_width : ndarray, shape (K + C,)
        Width (frames) of the Gaussian that gives noise their lag-one autocorrelation.
    """

    means: np.ndarray
    deviations: np.ndarray
    transmat: np.ndarray
    expected: np.ndarray
    frames: int
    target_range: np.ndarray
    range_gain: np.ndarray
    detail_sd: np.ndarray
    detail_width: np.ndarray


def state_means(model) -> np.ndarray:
    """Each state's output mean, shape (N, K): a Gaussian HMM's means, a mixture's weighted mean.

    Raises
    ------
    ValueError
        For a model with no single chain of states (a factorial HMM).
    """
    means = getattr(model, "means_", None)
    if means is None or not hasattr(model, "log_emission") or getattr(model, "n_chains", 1) != 1:
        raise ValueError(
            f"sampled motion needs single-chain primitives (model 'hmm' or 'gmm-hmm'), "
            f"not {type(model).__name__}; generate the mean path instead (motion='mean'; --motion mean)"
        )
    if means.ndim == 3:  # GMMHMM: (N, M, K) components weighted by (N, M)
        return np.einsum("nm,nmk->nk", model.weights_, means)
    return np.asarray(means, dtype=float)


def repetition_model(
    model, exemplars: list[np.ndarray], carried: list[np.ndarray] | None = None
) -> RepetitionModel:
    """Align each exemplar to ``model``'s states and gather what sampling needs.

    Parameters
    ----------
    model : GaussianHMM or GMMHMM
        The primitive's (left-right) HMM.
    exemplars : list of ndarray, each shape (T_e, K)
        Its repetitions, in model space.
    carried : list of ndarray, each shape (T_e, C), optional
        Columns the model does not hold but a sample should carry along
        (the feet's height above the floor, say): aligned and drawn with the
        others, neither stretched nor given detail. A sample then has K + C columns.

    Returns
    -------
    RepetitionModel
    """
    mu = state_means(model)
    N, K = mu.shape
    C = 0 if carried is None else carried[0].shape[1]
    if carried is not None and [len(c) for c in carried] != [len(x) for x in exemplars]:
        raise ValueError("carried columns need one row per exemplar frame")
    stay = np.clip(np.diag(model.transmat_), 0.0, 1.0 - 1e-6)
    expected = finite_durations(1.0 / (1.0 - stay))
    frames = int(round(np.mean([len(x) for x in exemplars]))) if exemplars else N
    sigma = _smoothing(expected, max(2, frames))
    aligned, residuals = [], []
    for e, x in enumerate(exemplars):
        _, st = viterbi(model.log_emission(x), model.startprob_, model.transmat_)
        xc = x if carried is None else np.hstack([x, carried[e]])
        m = np.full((N, K + C), np.nan)  # a state it does not visit: no key pose of its own
        held = np.bincount(st, minlength=N).astype(float)
        for i in range(N):
            hit = st == i
            if hit.any():
                m[i] = xc[hit].mean(axis=0)
        aligned.append(m)
        visited = held > 0  # the path through the states it visits, for as long as it held each
        own = path_through(m[visited, :K], held[visited], sigma)
        residuals.append(x - own[: len(x)])
    A = np.stack(aligned) if aligned else np.zeros((0, N, K + C))
    # the Gaussian of repetitions is centred on their mean aligned key poses (a state no exemplar
    # visits keeps the HMM's mean, and the carried columns' overall mean)
    fallback = (
        np.hstack([mu, np.broadcast_to(np.nanmean(np.concatenate(carried), axis=0), (N, C))]) if C else mu
    )
    visits = (~np.isnan(A)).sum(axis=0) if len(A) else np.zeros((N, K + C))
    base = np.where(visits > 0, np.nansum(A, axis=0) / np.maximum(visits, 1), fallback)
    A = np.where(np.isnan(A), base[None], A)  # a state it does not visit: no deviation
    sd, width = _detail(residuals, K)
    # the repetitions' own range, detail and all (a draw's is measured with its detail too)
    target = np.mean([np.ptp(x, axis=0) for x in exemplars], axis=0) if exemplars else np.zeros(K)
    rep = RepetitionModel(
        means=base,
        deviations=A - base[None],
        transmat=np.asarray(model.transmat_, dtype=float),
        expected=expected,
        frames=max(2, frames),
        target_range=np.concatenate([target, np.zeros(C)]),
        range_gain=np.ones(K + C),
        detail_sd=np.concatenate([sd, np.zeros(C)]),
        detail_width=np.concatenate([width, np.ones(C)]),
    )
    # the gain that takes an average draw's range to the repetitions' average range: measured on
    # draws of a fixed generator of its own (the caller's is not touched), so every draw shares it
    own = np.random.default_rng(0)
    drawn = np.mean(
        [np.ptp(sample_repetition(rep, own, restore=False), axis=0) for _ in range(GAIN_DRAWS)],
        axis=0,
    )
    gain = np.concatenate([np.clip(target / np.maximum(drawn[:K], 1e-12), 1.0, MAX_GAIN), np.ones(C)])
    return replace(rep, range_gain=gain)


def _smoothing(expected: np.ndarray, frames: int) -> float:
    """The path's smoothing width (frames): a quarter of the shortest expected state, at ``frames`` long."""
    return 0.25 * float(expected.min()) * frames / float(expected.sum())


def _detail(residuals: list[np.ndarray], K: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-feature standard deviation and smoothing width (frames) of the residuals, shapes (K,), (K,).

    What every repetition shares (a key-pose path misses the same corners of
    each) is not variation: the residuals are brought to a common length and
    their mean is taken out first (the spread rescaled by ``E / (E - 1)``).
    """
    rs = [r for r in residuals if len(r) >= 3]
    if len(rs) < 2:
        return np.zeros(K), np.ones(K)
    n = int(round(np.mean([len(r) for r in rs])))
    t = np.linspace(0.0, 1.0, n)
    common = np.stack([_interp_columns(t, np.linspace(0.0, 1.0, len(r)), r) for r in rs])
    rs = list((common - common.mean(axis=0)) * np.sqrt(len(rs) / (len(rs) - 1)))
    sd = np.concatenate(rs).std(axis=0)
    lag = sum((r[1:] * r[:-1]).sum(axis=0) for r in rs)
    var = sum((r[:-1] ** 2).sum(axis=0) for r in rs)
    rho = np.clip(lag / np.maximum(var, 1e-300), 0.05, 0.995)
    return sd, np.sqrt(-1.0 / (4.0 * np.log(rho)))


def sample_repetition(
    rep: RepetitionModel,
    rng: np.random.Generator,
    scale: float = 1.0,
    restore: bool = True,
    detail: bool = True,
) -> np.ndarray:
    """One sampled repetition, model space, shape (T, K) with T drawn (at least 2).

    Parameters
    ----------
    rep : RepetitionModel
    rng : numpy.random.Generator
    scale : float
        Spread of the poses relative to the repetitions' (0: the HMM's state means).
    restore : bool
        Stretch each column by the primitive's range gain (``rep.range_gain``).
    detail : bool
        Add the repetitions' smooth detail about their key-pose paths.
    """
    E = len(rep.deviations)
    means = rep.means
    if E >= 2 and scale > 0:
        w = rng.standard_normal(E) * (scale / np.sqrt(E - 1))
        means = means + np.tensordot(w, rep.deviations, axes=1)
    dur = sample_durations(rep.transmat, rng)
    dur *= rep.frames / rep.expected.sum()  # the HMM's time scale, as the mean path has it
    path = path_through(means, np.maximum(dur, 1e-3), _smoothing(rep.expected, rep.frames))
    if len(path) < 2:
        path = np.repeat(path, 2, axis=0)
    if detail and rep.detail_sd.any():
        path = path + smooth_noise(len(path), rep.detail_sd, rep.detail_width, rng)
    return stretch(path, rep.range_gain) if restore else path


def smooth_noise(n: int, sd: np.ndarray, width: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Gaussian noise, shape (n, K): column k filtered by a Gaussian of ``width[k]`` frames, std ``sd[k]``."""
    pad = int(np.ceil(4 * float(np.max(width)))) + 1
    z = rng.standard_normal((n + 2 * pad, len(sd)))
    # every column's kernel, centred in one (2R + 1, K) table: the padding covers each kernel's reach,
    # so the frames kept are each column's Gaussian filter of the noise (gaussian_filter1d's, at once)
    radius = (4.0 * np.asarray(width, dtype=float) + 0.5).astype(int)
    R = int(radius.max())
    x = np.arange(-R, R + 1)[:, None]
    k = np.where(np.abs(x) <= radius, np.exp(-0.5 * (x / np.asarray(width, dtype=float)) ** 2), 0.0)
    k /= k.sum(axis=0)
    out = np.zeros((n, len(sd)))
    for j in range(2 * R + 1):
        out += k[j] * z[pad - R + j : pad - R + j + n]
    return out * (np.asarray(sd, dtype=float) / np.maximum(np.sqrt((k**2).sum(axis=0)), 1e-12))
