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
   from the HMM's state means: ``mu + scale * sum_e w_e (m_e - mean_e m_e) / sqrt(E - 1)``,
   ``w ~ N(0, I_E)`` (probabilistic PCA of the repetitions, with every
   component kept). One draw for the whole repetition: joints that move
   together in the repetitions move together in the sample, and the offsets
   are correlated in time as a real repetition's are.
3. The path through the drawn state means, linearly interpolated between
   state centres and smoothed by a Gaussian of a quarter of the *expected*
   shortest state (so a short draw does not make a corner), then stretched
   per feature to the repetitions' mean range (the "global variance"
   restoration of HMM speech synthesis, :func:`~hhmm_gym.hmm.trajectory.restore_range`):
   state means average a movement's extremes away.

``scale=0`` keeps only the sampled timing; ``restore=False`` leaves the range as drawn.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..hmm.recursions import viterbi
from ..hmm.trajectory import finite_durations, path_through, restore_range, sample_durations


@dataclass(frozen=True)
class RepetitionModel:
    """What a sampled repetition of one primitive is drawn from (model space).

    Attributes
    ----------
    means : ndarray, shape (N, K)
        The HMM's state means (of the pose columns and any others the model holds).
    deviations : ndarray, shape (E, N, K)
        Each exemplar's aligned state means minus their mean over exemplars
        (zero for a state an exemplar does not visit).
    transmat : ndarray, shape (N, N)
    expected : ndarray, shape (N,)
        Expected frames per state (the absorbing last state: the mean of the others).
    frames : int
        Mean exemplar length, the repetition's expected length.
    target_range : ndarray, shape (K,)
        Mean range (max - min) of each column over the exemplars.
    """

    means: np.ndarray
    deviations: np.ndarray
    transmat: np.ndarray
    expected: np.ndarray
    frames: int
    target_range: np.ndarray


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
            f"not {type(model).__name__}; generate the mean path instead (motion='mean')"
        )
    if means.ndim == 3:  # GMMHMM: (N, M, K) components weighted by (N, M)
        return np.einsum("nm,nmk->nk", model.weights_, means)
    return np.asarray(means, dtype=float)


def repetition_model(model, exemplars: list[np.ndarray]) -> RepetitionModel:
    """Align each exemplar to ``model``'s states and gather what sampling needs.

    Parameters
    ----------
    model : GaussianHMM or GMMHMM
        The primitive's (left-right) HMM.
    exemplars : list of ndarray, each shape (T_e, K)
        Its repetitions, in model space.

    Returns
    -------
    RepetitionModel
    """
    mu = state_means(model)
    N = len(mu)
    aligned = []
    for x in exemplars:
        _, st = viterbi(model.log_emission(x), model.startprob_, model.transmat_)
        m = mu.copy()
        for i in range(N):
            hit = st == i
            if hit.any():
                m[i] = x[hit].mean(axis=0)
        aligned.append(m)
    A = np.stack(aligned) if aligned else np.zeros((0, N, mu.shape[1]))
    stay = np.clip(np.diag(model.transmat_), 0.0, 1.0 - 1e-6)
    frames = int(round(np.mean([len(x) for x in exemplars]))) if exemplars else N
    target = np.mean([np.ptp(x, axis=0) for x in exemplars], axis=0) if exemplars else np.zeros(mu.shape[1])
    return RepetitionModel(
        means=mu,
        deviations=A - A.mean(axis=0) if len(A) else A,
        transmat=np.asarray(model.transmat_, dtype=float),
        expected=finite_durations(1.0 / (1.0 - stay)),
        frames=max(2, frames),
        target_range=target,
    )


def sample_repetition(
    rep: RepetitionModel, rng: np.random.Generator, scale: float = 1.0, restore: bool = True
) -> np.ndarray:
    """One sampled repetition, model space, shape (T, K) with T drawn (at least 2).

    Parameters
    ----------
    rep : RepetitionModel
    rng : numpy.random.Generator
    scale : float
        Spread of the poses relative to the repetitions' (0: the HMM's state means).
    restore : bool
        Stretch each column to the repetitions' mean range.
    """
    E = len(rep.deviations)
    means = rep.means
    if E >= 2 and scale > 0:
        w = rng.standard_normal(E) * (scale / np.sqrt(E - 1))
        means = means + np.tensordot(w, rep.deviations, axes=1)
    dur = sample_durations(rep.transmat, rng)
    dur *= rep.frames / rep.expected.sum()  # the HMM's time scale, as the mean path has it
    sigma = 0.25 * float(rep.expected.min()) * rep.frames / float(rep.expected.sum())
    path = path_through(means, np.maximum(dur, 1e-3), sigma)
    if len(path) < 2:
        path = np.repeat(path, 2, axis=0)
    return restore_range(path, rep.target_range) if restore else path
