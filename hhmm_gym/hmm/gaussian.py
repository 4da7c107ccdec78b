"""A Gaussian-output hidden Markov model, scikit-learn style.

One module, one estimator, above the usual 400 lines: fitting, scoring, sampling, generation and
parameter checks of GaussianHMM belong together (as in hmmlearn's hmm.py); the recursions and
compiled kernels live apart.

Settings are constructor arguments; what the model learned are attributes
with a trailing underscore (``startprob_``, ``transmat_``, ``means_``,
``covars_``), as in hmmlearn, whose maths this model reproduces (the test
suite checks it against hmmlearn). What it does differently:

* left-right models keep their forbidden transitions exactly zero through
  training (no refilling by normalisation);
* a state that no sequence visits keeps its previous parameters instead of
  turning into NaN;
* covariances are floored at ``min_covar`` by clipping (diagonal) or by
  clipping eigenvalues (full), which is the constrained maximum-likelihood
  update, so Baum-Welch stays monotone and still joints never give a
  singular model;
* every recursion runs over a whole batch of sequences at once.
"""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Sequence

import numpy as np

from .. import backend, state_checks
from ..saving import Saved
from .base import COVARIANCE_TYPES, SAVED_SETTINGS, BaseHMM, check_choice, check_count
from .emissions import diag_log_density, floor_diag, floor_full, full_log_density
from .recursions import _kernels, backward_batch, forward_batch, viterbi
from .trajectory import mean_path, state_order
from .validation import as_sequences, stacked

logger = logging.getLogger(__name__)

# Below this expected count a state (or a row) counts as "not visited" and
# keeps its previous parameters.
_VISIT_EPS = 1e-10
# Upper bound on padded (sequence x frame x max(state, feature)) entries per
# batch, to bound the memory of one E-step batch (~32 MB per array).
_BATCH_BUDGET = 4_000_000
_LEARNED = ("startprob_", "transmat_", "means_", "covars_")


@functools.lru_cache(maxsize=64)
def _transition_mask(N: int, topology: str, max_jump: int) -> np.ndarray:
    if topology == "ergodic":
        mask = np.ones((N, N), dtype=bool)
    else:
        i, j = np.indices((N, N))
        mask = (j >= i) & (j <= i + max_jump)
    mask.flags.writeable = False
    return mask


def _fit_kernels():
    return backend.compiled_module("hhmm_gym.hmm.fit_kernels")


def kmeans_plusplus(X: np.ndarray, k: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """k-means++ seeding (Arthur & Vassilvitskii, 2007): ``k`` frames drawn by D^2 sampling.

    The first centre is a uniformly drawn frame; each next one is frame
    ``i`` with probability ``D(i)^2 / sum_j D(j)^2``, ``D`` the distance to
    the nearest centre so far. Where every frame lies on a centre
    (``sum D^2 = 0``) the next one is drawn uniformly.

    Why not :func:`sklearn.cluster.kmeans_plusplus` (measured, scikit-learn 1.9):

    * it cannot draw from the caller's :class:`numpy.random.Generator`
      (``random_state`` is an int or a ``RandomState``; a Generator raises
      ``InvalidParameterError``, a ``ValueError``). Every model here is
      seeded by one Generator, ``np.random.default_rng(seed)``, that
      k-means++ and the draws after it share, so one seed reproduces a whole
      run; sklearn with an int drawn from that Generator takes other centres
      and shifts every later draw.
    * by default it is the *greedy* variant (the best of ``2 + ln k``
      candidates per centre), a different distribution; with
      ``n_local_trials=1`` it is this one.
    * swapped in (an int seed drawn from the Generator, greedy or
      ``n_local_trials=1``), ``hhmm-gym learn --set library.model=gmm-hmm``
      printed the same figures, but 145 of the 530 arrays of the learner it
      saved changed (42 in shape; mixture means by up to 1.6) and it fitted a
      different number of models (690 k-means calls against 750 or 1215):
      the committed gmm-hmm results (``results/eval_models.*``,
      ``results/eval_cmu_models_gmm-hmm.*``) would change. (The default
      single-Gaussian learner never calls k-means.)
    * it is no faster at the sizes met here (2 shared cores): X of shape
      (27, 118), k = 2 (a segment's frames in one state of a mixture
      primitive) 0.08 ms here, 1.0 ms (``n_local_trials=1``) and 1.1 ms
      (greedy) in sklearn; (3111, 118), k = 6: 4.0, 4.4 and 45 ms.

    ``tests/test_dependency_equivalence.py`` checks this against sklearn's
    ``n_local_trials=1`` in distribution: the law of the first centres drawn
    (both against the exact D^2 probabilities), how often the centres fall
    one in each of well-separated clusters, and, after :func:`kmeans`'s
    Lloyd iterations, how often the best inertia is reached.

    Parameters
    ----------
    X : ndarray, shape (T, K)
    k : int
    rng : numpy.random.Generator
        The draws: one ``integers`` for the first centre, then one ``choice``
        (or ``integers``) per further centre.

    Returns
    -------
    centres : ndarray of float, shape (k, K)
        ``X[indices]``.
    indices : ndarray of int, shape (k,)
        The frames chosen, in order (a frame may repeat when fewer than
        ``k`` frames are distinct).
    """
    T = len(X)
    centres = np.empty((k, X.shape[1]))
    indices = np.empty(k, dtype=int)
    indices[0] = rng.integers(T)
    centres[0] = X[indices[0]]
    d2 = np.sum((X - centres[0]) ** 2, axis=1)
    for c in range(1, k):
        total = d2.sum()
        indices[c] = rng.choice(T, p=d2 / total) if total > 0 else rng.integers(T)
        centres[c] = X[indices[c]]
        d2 = np.minimum(d2, np.sum((X - centres[c]) ** 2, axis=1))
    return centres, indices


def kmeans(
    X: np.ndarray, k: int, rng: np.random.Generator, n_iter: int = 30
) -> tuple[np.ndarray, np.ndarray]:
    """k-means++ seeding (:func:`kmeans_plusplus`) followed by Lloyd iterations.

    Degenerate data (fewer distinct frames than clusters) is fine: the
    extra centres duplicate frames and their clusters may stay empty.

    Parameters
    ----------
    X : ndarray, shape (T, K)
    k : int
    rng : numpy.random.Generator
        Drawn from by the seeding (why not scikit-learn's: :func:`kmeans_plusplus`).
    n_iter : int
        At most this many Lloyd iterations (fewer once the labels stop changing).

    Returns
    -------
    centres : ndarray, shape (k, K)
    labels : ndarray of int, shape (T,)
    """
    T = len(X)
    centres, _ = kmeans_plusplus(X, k, rng)
    labels = np.zeros(T, dtype=int)
    for it in range(n_iter):
        dist = (X * X).sum(1)[:, None] - 2.0 * X @ centres.T + (centres * centres).sum(1)[None]
        new = np.argmin(dist, axis=1)
        if it > 0 and np.array_equal(new, labels):
            break
        labels = new
        for c in range(k):
            members = X[labels == c]
            if len(members):
                centres[c] = members.mean(0)
    return centres, labels


def _expected_transitions(
    la: np.ndarray,
    lb: np.ndarray,
    log_obs: np.ndarray,
    lA: np.ndarray,
    A: np.ndarray,
    ll: np.ndarray,
    tvalid: np.ndarray,
) -> np.ndarray:
    """Sum over sequences and frames of ``P(q_t = i, q_{t+1} = j | O)``.

    ``xi_t(i, j)`` factorises as ``a(i) A_ij b(j) / z_t`` with
    ``a = exp(la_t - max la_t)`` and ``b = exp(lo_{t+1} + lb_{t+1} - max)``,
    both in [0, 1], and ``z_t = a^T A b`` (every xi_t sums to one). So the
    whole sum is one matrix product. Where ``z_t`` is too small to trust
    (paths through states whose scaled weight underflowed), those frames
    are recomputed exactly in log space.

    Parameters
    ----------
    la, lb, log_obs : ndarray, shape (B, T, N)
    lA, A : ndarray, shape (N, N)
        Log and linear transition matrix.
    ll : ndarray, shape (B,)
    tvalid : ndarray of bool, shape (B, T - 1)
        Whether frame t + 1 is a real (not padding) frame.

    Returns
    -------
    ndarray, shape (N, N)
    """
    N = A.shape[0]
    src = la[:, :-1]
    dst = log_obs[:, 1:] + lb[:, 1:]
    a = np.exp(src - src.max(-1, keepdims=True)).reshape(-1, N)
    b = np.exp(dst - dst.max(-1, keepdims=True)).reshape(-1, N)
    z = np.einsum("ti,ti->t", a @ A, b)
    ok = (z > 1e-200) & tvalid.reshape(-1)
    out = A * ((a[ok] / z[ok, None]).T @ b[ok])
    redo = np.flatnonzero(~ok & tvalid.reshape(-1))
    if redo.size:
        bi, ti = np.unravel_index(redo, tvalid.shape)
        log_xi = la[bi, ti, :, None] + lA[None] + dst[bi, ti, None, :] - ll[bi, None, None]
        out += np.exp(log_xi).sum(0)
    return out


class GaussianHMM(BaseHMM):
    """Hidden Markov model with Gaussian emissions.

    The constructor stores its arguments; ``fit`` (or the first use of arrays set by hand) checks
    them, as in hmmlearn (:class:`~hhmm_gym.hmm.base.BaseHMM`).

    Parameters
    ----------
    n_states : int
        Number of hidden states N.
    topology : {"left-right", "ergodic"}
        ``"left-right"``: state i may move only to states i..i+max_jump and
        starts in state 0 (the usual model of a motion primitive).
        ``"ergodic"``: any transition is allowed.
    max_jump : int
        Largest forward jump of a left-right model (1 = no skipping).
    covariance_type : {"diag", "full"}
    min_covar : float
        Floor on variances (diag) or covariance eigenvalues (full).
    n_iter : int
        Largest number of Baum-Welch iterations.
    tol : float
        Stop when the total training log-likelihood improves by less than
        this (absolute, summed over sequences, as in hmmlearn).
    params : str
        Which parameters training updates: any of ``"s"`` (start), ``"t"``
        (transitions), ``"m"`` (means), ``"c"`` (covariances).
    init_params : str
        Which parameters ``fit`` initialises from the data; the others must
        be set beforehand.
    random_state : int, numpy.random.Generator or None
        Seed for initialisation (k-means for ergodic models) and sampling.

    Attributes
    ----------
    startprob_ : ndarray, shape (N,)
    transmat_ : ndarray, shape (N, N)
    means_ : ndarray, shape (N, K)
    covars_ : ndarray, shape (N, K) for "diag" or (N, K, K) for "full"
    n_features_ : int or None
        K, set by ``fit`` or by assigning ``means_`` (None before).
    history_ : list of float
        Total training log-likelihood before each M-step of the last ``fit``.
    converged_ : bool
    n_iter_ : int
        Iterations performed by the last ``fit``.
    """

    _saved = Saved(
        attributes=SAVED_SETTINGS
        | {
            "startprob_",
            "transmat_",
            "means_",
            "covars_",
            "max_jump",
            "covariance_type",
            "params",
            "init_params",
        },
        caches={"_checked"},
        check=state_checks.gaussian_state,
    )  # what a learner file holds of it (hhmm_gym.saving)

    primitive_model = "hmm"
    _learned = _LEARNED
    _features_at = ("means_", 1)

    def __init__(
        self,
        n_states: int = 5,
        topology: str = "left-right",
        max_jump: int = 1,
        covariance_type: str = "diag",
        min_covar: float = 1e-3,
        n_iter: int = 20,
        tol: float = 1e-3,
        params: str = "stmc",
        init_params: str = "stmc",
        random_state: int | np.random.Generator | None = None,
    ) -> None:
        super().__init__(n_states, topology, min_covar, n_iter, tol, random_state)
        self.max_jump, self.covariance_type = max_jump, covariance_type
        self.params, self.init_params = params, init_params

    @classmethod
    def for_primitive(cls, config, n_states: int) -> GaussianHMM:
        """A left-right model of ``n_states`` states with the library's variance floor and iterations."""
        return cls(n_states, min_covar=config.min_covar, n_iter=config.n_iter)

    def _check_settings(self) -> None:
        self.max_jump = check_count(self.max_jump, "max_jump")
        check_choice(self.covariance_type, "covariance_type", COVARIANCE_TYPES)
        for name in ("params", "init_params"):
            value = getattr(self, name)
            if not isinstance(value, str) or set(value) - set("stmc"):
                raise ValueError(f"{name} must be a string of the letters 's', 't', 'm', 'c', got {value!r}")

    # ------------------------------------------------------------------ setup
    @property
    def transition_mask(self) -> np.ndarray:
        """Allowed transitions, shape (N, N), bool (read-only, shared by models of one shape)."""
        return _transition_mask(self.n_states, self.topology, self.max_jump)

    @property
    def min_length(self) -> int:
        """Fewest frames in which a left-right model can reach its last state."""
        if self.topology == "ergodic":
            return 1
        return math.ceil((self.n_states - 1) / self.max_jump) + 1

    def _even_split_sums(self, seqs: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per-state sums of frames, of their squares (outer products if full) and frame counts.

        Even split in time: frame t of a length-T sequence goes to state
        floor(t N / T); a state left without frames takes its nearest one.
        """
        N, K = self.n_states, seqs[0].shape[1]
        if self._fused():
            return _fit_kernels().diag_lr_init(*stacked(seqs), N)
        sums = np.zeros((N, K))
        sq = np.zeros((N, K, K)) if self.covariance_type == "full" else np.zeros((N, K))
        counts = np.zeros(N)
        for s in seqs:
            T = len(s)
            st = np.minimum((np.arange(T) * N) // T, N - 1)
            for k in range(N):
                idx = np.flatnonzero(st == k)
                if idx.size == 0:
                    idx = np.array([min(T - 1, int((k + 0.5) * T / N))])
                xs = s[idx]
                sums[k] += xs.sum(0)
                sq[k] += xs.T @ xs if self.covariance_type == "full" else (xs * xs).sum(0)
                counts[k] += len(idx)
        return sums, sq, counts

    def _init_params(self, seqs: list[np.ndarray]) -> None:
        N = self.n_states
        K = seqs[0].shape[1]
        mask = self.transition_mask
        if self.topology == "left-right":
            sums, sq, counts = self._even_split_sums(seqs)
            means = sums / counts[:, None]
            mean_len = float(np.mean([len(s) for s in seqs]))
            stay = float(np.clip(1.0 - N / mean_len, 0.1, 0.99)) if mean_len > N else 0.5
            trans = np.zeros((N, N))
            for i in range(N):
                allowed = np.flatnonzero(mask[i])
                if len(allowed) == 1:
                    trans[i, i] = 1.0
                else:
                    trans[i, i] = stay
                    trans[i, allowed[allowed != i]] = (1.0 - stay) / (len(allowed) - 1)
            start = np.zeros(N)
            start[0] = 1.0
            if self.covariance_type == "full":
                covs = sq / counts[:, None, None] - np.einsum("ik,il->ikl", means, means)
            else:
                covs = sq / counts[:, None] - means**2
        else:
            X = np.concatenate(seqs)
            rng = self._rng()
            means, labels = kmeans(X, N, rng)
            covs_list = []
            global_var = X.var(axis=0)
            for k in range(N):
                xs = X[labels == k]
                if len(xs) < 2:
                    c = np.diag(global_var) if self.covariance_type == "full" else global_var
                elif self.covariance_type == "full":
                    c = np.cov(xs.T, bias=True).reshape(K, K)
                else:
                    c = xs.var(axis=0)
                covs_list.append(c)
            covs = np.array(covs_list)
            start = np.full(N, 1.0 / N)
            trans = np.full((N, N), 0.5 / N) + 0.5 * np.eye(N) if N > 1 else np.ones((1, 1))
            trans /= trans.sum(1, keepdims=True)
        covs = (
            floor_full(covs, self.min_covar)
            if self.covariance_type == "full"
            else floor_diag(covs, self.min_covar)
        )
        if "s" in self.init_params:
            self.startprob_ = start
        if "t" in self.init_params:
            self.transmat_ = trans
        if "m" in self.init_params:
            self.means_ = means
        if "c" in self.init_params:
            self.covars_ = covs

    def _check_fitted(self) -> None:
        # The learned arrays already checked, kept by reference: assigning a new array to any
        # of them (as fit does) makes the next call check again. In-place edits are not seen.
        learned = tuple(getattr(self, a, None) for a in ("startprob_", "transmat_", "means_", "covars_"))
        seen = getattr(self, "_checked", None)
        if seen is not None and all(a is b for a, b in zip(learned, seen, strict=True)):
            return
        self._check_fitted_arrays()
        self._checked = learned

    def _check_fitted_arrays(self) -> None:
        BaseHMM._check_fitted(self)  # every learned array set
        self._check()
        N, K = self.n_states, self.n_features_
        shapes = {
            "startprob_": (N,),
            "transmat_": (N, N),
            "means_": (N, K),
            "covars_": (N, K, K) if self.covariance_type == "full" else (N, K),
        }
        for name, shape in shapes.items():
            arr = np.asarray(getattr(self, name))
            if arr.shape != shape:
                raise ValueError(f"{name} has shape {arr.shape}, expected {shape}")
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"{name} contains NaN or inf")
        # np.allclose(sums, 1.0) written out: it is the slow part of a check every fit triggers
        sums = np.append(np.sum(self.transmat_, axis=1), np.sum(self.startprob_))
        if not np.all(np.abs(sums - 1.0) <= 1e-08 + 1e-05):
            raise ValueError("startprob_ and every row of transmat_ must sum to 1")

    # --------------------------------------------------------------- emission
    def log_emission(self, X: np.ndarray) -> np.ndarray:
        """Emission log-densities of every frame under every state.

        Parameters
        ----------
        X : ndarray, shape (T, K)
            Observations, one row per frame. Not checked here, unlike the base's (a NaN frame
            gives a NaN row): ``score``, ``score_samples``, ``decode`` and ``fit`` check first.

        Returns
        -------
        ndarray, shape (T, N)
            ``log N(x_t; mu_j, Sigma_j)`` at ``[t, j]``.
        """
        if self.covariance_type == "diag":
            if backend.compiled():
                return _kernels().diag_log_density(
                    np.ascontiguousarray(X, dtype=np.float64), *self._diag_params()
                )
            return diag_log_density(X, self.means_, self.covars_)
        return full_log_density(X, self.means_, self.covars_)

    def _fused(self) -> bool:
        """Whether the compiled whole-model loops (diagonal emissions inside the recursion) apply."""
        return self.covariance_type == "diag" and backend.compiled()

    def _diag_params(self) -> tuple[np.ndarray, np.ndarray]:
        return (
            np.ascontiguousarray(self.means_, dtype=np.float64),
            np.ascontiguousarray(self.covars_, dtype=np.float64),
        )

    def _log_params(self) -> tuple[np.ndarray, np.ndarray]:
        with np.errstate(divide="ignore"):
            return np.log(self.startprob_), np.log(self.transmat_)

    def _batches(self, seqs: list[np.ndarray]):
        """Group sequences of similar length into padded batches."""
        order = np.argsort([len(s) for s in seqs], kind="stable")
        N = self.n_states
        start = 0
        while start < len(order):
            stop = start + 1
            while stop < len(order):
                T = len(seqs[order[stop]])
                if (stop - start + 1) * T * max(N, self.n_features_) > _BATCH_BUDGET:
                    break
                stop += 1
            idx = order[start:stop]
            T = len(seqs[idx[-1]])
            log_obs = np.zeros((len(idx), T, N))
            lengths = np.empty(len(idx), dtype=int)
            for b, i in enumerate(idx):
                log_obs[b, : len(seqs[i])] = self.log_emission(seqs[i])
                lengths[b] = len(seqs[i])
            yield idx, log_obs, lengths
            start = stop

    # ---------------------------------------------------------------- scoring
    def _log_likelihood(self, seqs: list[np.ndarray]) -> np.ndarray:
        lpi, lA = self._log_params()
        if self._fused():
            X, offsets = stacked(seqs)
            return _kernels().diag_log_likelihood(X, offsets, *self._diag_params(), lpi, lA)
        out = np.empty(len(seqs))
        for idx, log_obs, lengths in self._batches(seqs):
            _, ll = forward_batch(log_obs, lengths, lpi, lA)
            out[idx] = ll
        return out

    def log_likelihood_stacked(self, X: np.ndarray, offsets: np.ndarray) -> np.ndarray:
        """As :meth:`BaseHMM.log_likelihood_stacked`, without copying the frames when compiled."""
        self._check_fitted()
        if self._fused() and X.shape[1] == self.n_features_:
            lpi, lA = self._log_params()
            return _kernels().diag_log_likelihood(X, offsets, *self._diag_params(), lpi, lA)
        return self.log_likelihood([X[a:b] for a, b in zip(offsets[:-1], offsets[1:], strict=True)])

    def score_samples(self, X: np.ndarray) -> tuple[float, np.ndarray]:
        """Log-likelihood and state posteriors of one sequence (hmmlearn's ``score_samples``).

        Parameters
        ----------
        X : ndarray, shape (T, K)
            One sequence, checked for shape and finiteness.

        Returns
        -------
        log_likelihood : float
            ``log P(X | model)``, by the forward procedure.
        posteriors : ndarray, shape (T, N)
            ``P(q_t = i | X)`` from the forward-backward product; rows sum to 1.
        """
        self._check_fitted()
        (X,) = self._seqs([X], name="X")
        lpi, lA = self._log_params()
        log_obs = self.log_emission(X)[None]
        la, ll = forward_batch(log_obs, np.array([len(X)]), lpi, lA)
        if not np.isfinite(ll[0]):
            raise ValueError("X has zero probability under the model (check the left-right topology)")
        lb = backward_batch(log_obs, lA)
        return float(ll[0]), np.exp(la[0] + lb[0] - ll[0])

    def posteriors(self, X: np.ndarray) -> np.ndarray:
        """State posteriors ``P(q_t = i | X)``, shape (T, N)."""
        return self.score_samples(X)[1]

    def decode(self, X: np.ndarray) -> tuple[float, np.ndarray]:
        """The most likely state path (Viterbi), as hmmlearn's ``decode``.

        Parameters
        ----------
        X : ndarray, shape (T, K)
            One sequence of ``T`` frames, checked as :meth:`score_samples` checks it.

        Returns
        -------
        log_prob : float
            ``log P(X, q* | model)`` of the best path, not the sequence's likelihood.
        states : ndarray of int, shape (T,)
            ``q*``; a left-right model's path never moves backwards.
        """
        self._check_fitted()
        (X,) = self._seqs([X], name="X")
        return viterbi(self.log_emission(X), self.startprob_, self.transmat_)

    def predict(self, X: np.ndarray) -> np.ndarray:
        """Viterbi state path, shape (T,)."""
        return self.decode(X)[1]

    # ---------------------------------------------------------------- fitting
    def _accumulate(self, seqs: list[np.ndarray]) -> dict[str, np.ndarray | float]:
        """E-step: expected sufficient statistics summed over all sequences."""
        if self._fused():
            return self._accumulate_compiled(seqs)
        return self._accumulate_numpy(seqs)

    def _accumulate_compiled(self, seqs: list[np.ndarray]) -> dict[str, np.ndarray | float]:
        lpi, lA = self._log_params()
        X, offsets = stacked(seqs)
        ll, start, trans, post, obs, obs2 = _kernels().diag_estep(X, offsets, *self._diag_params(), lpi, lA)
        bad = np.flatnonzero(~np.isfinite(ll))
        if bad.size:
            raise ValueError(f"sequence {int(bad[0])} has zero probability under the current model")
        return {"ll": float(ll.sum()), "start": start, "trans": trans, "post": post, "obs": obs, "obs2": obs2}

    def _accumulate_numpy(self, seqs: list[np.ndarray]) -> dict[str, np.ndarray | float]:
        """The numpy reference of the E-step (any covariance type)."""
        N, K = self.n_states, seqs[0].shape[1]
        lpi, lA = self._log_params()
        A = self.transmat_
        stats: dict[str, np.ndarray | float] = {
            "ll": 0.0,
            "start": np.zeros(N),
            "trans": np.zeros((N, N)),
            "post": np.zeros(N),
            "obs": np.zeros((N, K)),
            "obs2": np.zeros((N, K, K)) if self.covariance_type == "full" else np.zeros((N, K)),
        }
        for idx, log_obs, lengths in self._batches(seqs):
            la, ll = forward_batch(log_obs, lengths, lpi, lA)
            bad = np.flatnonzero(~np.isfinite(ll))
            if bad.size:
                raise ValueError(f"sequence {int(idx[bad[0]])} has zero probability under the current model")
            lb = backward_batch(log_obs, lA)
            B, T = log_obs.shape[:2]
            valid = np.arange(T)[None, :] < lengths[:, None]  # (B, T)
            gamma = np.exp(la + lb - ll[:, None, None]) * valid[:, :, None]
            stats["ll"] += float(ll.sum())
            stats["start"] += gamma[:, 0].sum(0)
            stats["post"] += gamma.sum((0, 1))
            if T > 1:
                stats["trans"] += _expected_transitions(la, lb, log_obs, lA, A, ll, valid[:, 1:])
            g = gamma.reshape(B * T, N)
            X = np.zeros((B, T, K))
            for b, i in enumerate(idx):
                X[b, : len(seqs[i])] = seqs[i]
            X = X.reshape(B * T, K)
            stats["obs"] += g.T @ X
            if self.covariance_type == "full":
                stats["obs2"] += np.einsum("ti,tk,tl->ikl", g, X, X, optimize=True)
            else:
                stats["obs2"] += g.T @ (X * X)
        return stats

    def _maximise(self, stats: dict) -> None:
        post = stats["post"]
        visited = post > _VISIT_EPS
        if "s" in self.params and stats["start"].sum() > _VISIT_EPS:
            self.startprob_ = stats["start"] / stats["start"].sum()
        if "t" in self.params:
            trans = stats["trans"] * self.transition_mask
            rows = trans.sum(1)
            ok = rows > _VISIT_EPS
            new = self.transmat_.copy()
            new[ok] = trans[ok] / rows[ok, None]
            self.transmat_ = new
        if "m" in self.params or "c" in self.params:
            denom = np.where(visited, post, 1.0)
            means = stats["obs"] / denom[:, None]
            if "c" in self.params:
                if self.covariance_type == "full":
                    cov = stats["obs2"] / denom[:, None, None] - np.einsum("ik,il->ikl", means, means)
                    cov = floor_full(cov, self.min_covar)
                    self.covars_ = np.where(visited[:, None, None], cov, self.covars_)
                else:
                    cov = floor_diag(stats["obs2"] / denom[:, None] - means**2, self.min_covar)
                    self.covars_ = np.where(visited[:, None], cov, self.covars_)
            if "m" in self.params:
                self.means_ = np.where(visited[:, None], means, self.means_)

    def fit(self, sequences: Sequence[np.ndarray] | np.ndarray) -> GaussianHMM:
        """Train with multi-sequence Baum-Welch.

        Parameters
        ----------
        sequences : list of ndarray, each shape (T_i, K), or one (T, K) array
            Left-right models need every sequence to have at least
            ``min_length`` frames.

        Returns
        -------
        self
        """
        self._check()
        seqs = as_sequences(sequences, n_features=None, name="sequences")
        if self.topology == "left-right":
            for i, s in enumerate(seqs):
                if len(s) < self.min_length:
                    raise ValueError(
                        f"sequence {i} has {len(s)} frames, fewer than the {self.min_length} a "
                        f"{self.n_states}-state left-right model (max_jump={self.max_jump}) needs "
                        "to reach its last state; use fewer states or a longer segment"
                    )
        if self.init_params:
            self._init_params(seqs)
        if self.init_params == "stmc" and self.topology == "left-right":
            self._mark_valid()  # every parameter set from the data: the even split, floored
        self._check_fitted()
        if self.n_features_ != seqs[0].shape[1]:
            raise ValueError(
                f"the sequences have {seqs[0].shape[1]} features but the preset means_ have "
                f"{self.n_features_}"
            )
        self.history_ = []
        self.converged_ = False
        self.n_iter_ = 0
        (self._fit_compiled if self._fused() else self._fit_loop)(seqs)
        logger.debug("fit: %d iterations, log-likelihood %s", self.n_iter_, self.history_[-1:])
        return self

    def _fit_loop(self, seqs: list[np.ndarray]) -> None:
        """``fit``'s iterations in Python: the E-step (compiled or numpy), then :meth:`_maximise`."""
        for it in range(self.n_iter):
            stats = self._accumulate(seqs)
            self.history_.append(stats["ll"])
            self.n_iter_ = it + 1
            if it > 0 and stats["ll"] - self.history_[-2] < self.tol:
                self.converged_ = True
                break
            self._maximise(stats)

    def _fit_compiled(self, seqs: list[np.ndarray]) -> None:
        """``fit``'s iterations in one compiled call (:func:`~hhmm_gym.hmm.fit_kernels.diag_fit`)."""
        X, offsets = stacked(seqs)
        update = np.array([p in self.params for p in "stmc"], dtype=np.bool_)
        out = _fit_kernels().diag_fit(
            X, offsets, *(np.ascontiguousarray(getattr(self, a), dtype=np.float64) for a in _LEARNED),
            self.transition_mask, self.min_covar, self.n_iter, self.tol, _VISIT_EPS, update,
        )  # fmt: skip
        *learned, history, n_iter, converged, bad = out
        for name, value, flag in zip(_LEARNED, learned, "stmc", strict=True):
            if flag in self.params:
                setattr(self, name, value)
        self.history_ = [float(v) for v in history]
        self.n_iter_ = int(n_iter)
        self.converged_ = bool(converged)
        if bad >= 0:
            raise ValueError(f"sequence {int(bad)} has zero probability under the current model")
        self._mark_valid()  # rows renormalised, variances floored

    def _mark_valid(self) -> None:
        """Record parameters this class just computed as checked (they are valid by construction,
        if finite: huge frames can overflow), so the next call does not check them again."""
        if np.isfinite(self.means_).all() and np.isfinite(self.covars_).all():
            self._checked = tuple(getattr(self, a) for a in _LEARNED)

    def held_out_log_likelihood(
        self, sequences: Sequence[np.ndarray] | np.ndarray, folds: np.ndarray
    ) -> np.ndarray:
        """Each sequence's log-likelihood under this model re-estimated without its fold.

        One M-step from this model's posteriors with the fold's expected
        statistics taken out of the total (downdating): the one-step
        approximation of training a model per fold, at the cost of one E-step
        and one scoring pass instead of a whole Baum-Welch per fold. Each
        sequence is scored by a model whose means, variances and transitions
        never saw it, which is what a held-out score is for (a model rates its
        own training sequences far above new ones). States only the fold
        visited keep this model's parameters.

        Parameters
        ----------
        sequences : list of ndarray, each shape (T_i, K)
            Usually the model's own training sequences.
        folds : ndarray of int, shape (S,)
            The fold of each sequence.

        Returns
        -------
        ndarray, shape (S,)
        """
        self._check_fitted()
        seqs = self._seqs(sequences)
        folds = np.asarray(folds)
        if folds.shape != (len(seqs),):
            raise ValueError(f"folds must have one entry per sequence ({len(seqs)}), got shape {folds.shape}")
        groups = [np.flatnonzero(folds == f) for f in np.unique(folds)]
        stats = [self._accumulate([seqs[i] for i in idx]) for idx in groups]
        total = {k: sum(st[k] for st in stats) for k in stats[0]}
        out = np.empty(len(seqs))
        for idx, st in zip(groups, stats, strict=True):
            m = self._copy()
            m._maximise({k: total[k] - st[k] for k in total})
            out[idx] = m.log_likelihood([seqs[i] for i in idx])
        return out

    def cross_validated_log_likelihood(
        self, sequences: Sequence[np.ndarray] | np.ndarray, folds: np.ndarray
    ) -> np.ndarray:
        """As :meth:`BaseHMM.cross_validated_log_likelihood`, every fold in one compiled call where
        it applies.

        A left-right diagonal model with ``params`` and ``init_params`` ``"stmc"`` on the compiled
        backend trains every fold in :func:`~hhmm_gym.hmm.fit_kernels.diag_lr_fit_folds`, with the
        same arithmetic as the fits one by one, so the scores are theirs bit for bit; other
        settings, and a fold whose fit would fail, fit one by one (and raise as :meth:`fit` does).
        """
        self._check()
        seqs, codes, n_folds = self._folds(sequences, folds)
        fused = self._fused() and self.topology == "left-right" and self.params == self.init_params == "stmc"
        if fused and all(len(s) >= self.min_length for s in seqs):  # (fit raises for a short one)
            out = self._folds_compiled(seqs, codes, n_folds)
            if out is not None:
                return out
        return self._fold_by_fold(seqs, codes, n_folds)

    def _folds_compiled(self, seqs: list[np.ndarray], codes: np.ndarray, n_folds: int) -> np.ndarray | None:
        """:meth:`cross_validated_log_likelihood` by :func:`~hhmm_gym.hmm.fit_kernels.diag_lr_fit_folds`;
        None where a fold's fit would raise (a sequence of zero probability, parameters that are
        not finite), so that the fits one by one raise it as :meth:`fit` does."""
        X, offsets = stacked(seqs)
        pis, As, mus, vs, bad = _fit_kernels().diag_lr_fit_folds(
            X, offsets, codes.astype(np.int64), self.transition_mask, self.min_covar, self.n_iter,
            self.tol, _VISIT_EPS,
        )  # fmt: skip
        if (bad >= 0).any() or not all(np.isfinite(a).all() for a in (pis, As, mus, vs)):
            return None
        out = np.empty(len(seqs))
        for f in range(n_folds):
            idx = np.flatnonzero(codes == f)
            with np.errstate(divide="ignore"):
                lpi, lA = np.log(pis[f]), np.log(As[f])
            Xf, off = stacked([seqs[i] for i in idx])
            out[idx] = _kernels().diag_log_likelihood(Xf, off, mus[f], vs[f], lpi, lA)
        return out

    def _copy(self) -> GaussianHMM:
        """A model with the same settings and (shared, never changed in place) learned arrays."""
        m = self._fresh()
        for a in _LEARNED:
            setattr(m, a, getattr(self, a))
        return m

    # ------------------------------------------------------------- generation
    def _scorer(self):
        return self.startprob_, self.transmat_, self.log_emission

    def _draw(self, states: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        z = rng.standard_normal((len(states), self.n_features_))
        if self.covariance_type == "diag":
            return self.means_[states] + z * np.sqrt(self.covars_[states])
        chol = np.linalg.cholesky(self.covars_)
        return self.means_[states] + np.einsum("tkl,tl->tk", chol[states], z)

    def generate_mean_trajectory(self, n_frames: int | None = None) -> np.ndarray:
        """A smooth, deterministic trajectory through the state means.

        The states are visited in order (left-right) or along the most
        likely chain from the most likely start (ergodic); each state gets a
        share of the frames proportional to its expected duration (the last
        state of a left-right model, which never leaves, gets the mean share);
        the piecewise-constant means are linearly interpolated between state
        centres and smoothed with a Gaussian of width a quarter of the
        shortest state share (:func:`~hhmm_gym.hmm.trajectory.mean_path`).

        Parameters
        ----------
        n_frames : int, optional
            Defaults to the sum of expected durations (rounded, at least N).

        Returns
        -------
        ndarray, shape (n_frames, K)
        """
        self._check_fitted()
        order = state_order(self.startprob_, self.transmat_, self.topology == "left-right")
        return mean_path(self.means_[order], self.expected_durations()[order], n_frames)

    # --------------------------------------------------------------- distance
    def default_sample_length(self) -> int:
        """Frames per sampled sequence used by ``kl_distance`` by default."""
        if self.topology == "left-right":
            dur = self.expected_durations()
            # Time to traverse the transient states, plus one typical stay in the last.
            T = dur[:-1].sum() + dur[:-1].mean() if self.n_states > 1 else 10.0
            return int(np.clip(round(T), self.n_states, 1000))
        return 100

    def kl_distance(
        self,
        other: GaussianHMM,
        sequences: Sequence[np.ndarray] | None = None,
        other_sequences: Sequence[np.ndarray] | None = None,
        n_sequences: int = 10,
        n_frames: int | None = None,
        random_state: int | np.random.Generator | None = None,
    ) -> float:
        """Symmetrised per-frame Kullback-Leibler distance between two HMMs.

        ``D(a, b) = mean_O (log P(O | a) - log P(O | b)) / T`` with ``O``
        drawn from (or observed for) ``a``; the result is
        ``(D(self, other) + D(other, self)) / 2``.

        Parameters
        ----------
        other : GaussianHMM
            With the same number of features.
        sequences, other_sequences : list of ndarray (T_i, K), optional
            Observations of each model (for example the segments it was
            trained on). When absent, ``n_sequences`` sequences of
            ``n_frames`` frames are sampled from the model.
        n_sequences : int
        n_frames : int, optional
            Defaults to each model's ``default_sample_length()``.
        random_state : int, Generator or None

        Returns
        -------
        float
            Non-negative in expectation; 0 for identical models.
        """
        self._check_fitted()
        other._check_fitted()
        if other.n_features_ != self.n_features_:
            raise ValueError(
                f"cannot compare models with {self.n_features_} and {other.n_features_} features"
            )
        rng = np.random.default_rng(random_state)

        def draw(model: GaussianHMM, given):
            if given is not None:
                return model._seqs(given, name="sequences")
            T = model.default_sample_length() if n_frames is None else int(n_frames)
            return [model.sample(T, random_state=rng)[0] for _ in range(int(n_sequences))]

        a_seqs = draw(self, sequences)
        b_seqs = draw(other, other_sequences)
        a_len = np.array([len(s) for s in a_seqs], dtype=float)
        b_len = np.array([len(s) for s in b_seqs], dtype=float)
        d_ab = np.mean((self.log_likelihood(a_seqs) - other.log_likelihood(a_seqs)) / a_len)
        d_ba = np.mean((other.log_likelihood(b_seqs) - self.log_likelihood(b_seqs)) / b_len)
        return float(0.5 * (d_ab + d_ba))
