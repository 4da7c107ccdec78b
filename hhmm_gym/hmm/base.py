"""What the project's HMMs share, in hmmlearn's shape: settings stored, checked at fit, one vocabulary.

:class:`BaseHMM` is the base of :class:`~hhmm_gym.hmm.GaussianHMM`,
:class:`~hhmm_gym.hmm.GMMHMM` and :class:`~hhmm_gym.hmm.FactorialHMM`. As in
hmmlearn (``hmmlearn.base.BaseHMM``) and scikit-learn, a constructor only
stores its arguments; :meth:`BaseHMM._check` validates them when ``fit``
runs. The three share one vocabulary: ``n_states``, ``topology``
(``"left-right"`` or ``"ergodic"``), ``min_covar``, ``n_iter``, ``tol`` and
``random_state``; after ``fit`` each has ``history_``, ``converged_`` and
``n_iter_``.

A subclass supplies its emission model through four hooks:

* ``_init(seqs)``: parameters from the data, when the model has none;
* ``em_step(seqs)``: one Baum-Welch iteration, returning the log-likelihood before it;
* ``_scorer()``: ``(startprob, transmat, log_emission)`` of the chain the
  forward pass runs on (a factorial model's joint chain);
* ``_draw(states, rng)``: frames drawn given a state path.

and names its learned arrays in ``_learned`` and the attribute and axis that
give its feature count in ``_features_at``. :data:`PRIMITIVE_MODELS` maps the
names a :class:`~hhmm_gym.primitives.LibraryConfig` gives (``model=``) to the
classes; a class builds its primitive model with :meth:`BaseHMM.for_primitive`.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable, Sequence
from typing import Any, ClassVar

import numpy as np

from ..validation import check_choice, check_number
from .recursions import forward
from .trajectory import expected_durations
from .validation import as_sequences

TOPOLOGIES = ("left-right", "ergodic")
COVARIANCE_TYPES = ("diag", "full")

# What a learner file holds of every model: the shared settings and record of the last fit, the
# chain's learned arrays (each class adds its own, hhmm_gym.saving).
SAVED_SETTINGS = frozenset(
    {
        "n_states",
        "topology",
        "min_covar",
        "n_iter",
        "tol",
        "random_state",
        "history_",
        "converged_",
        "n_iter_",
    }
)

# The primitive models a library can be built with: LibraryConfig.model -> class.
PRIMITIVE_MODELS: dict[str, type[BaseHMM]] = {}


class NotFittedError(RuntimeError, AttributeError):
    """A model used before ``fit`` (or before its learned arrays were set).

    Both a ``RuntimeError`` and an ``AttributeError``, as scikit-learn's ``NotFittedError`` is
    both a ``ValueError`` and an ``AttributeError``.
    """


def check_count(value: Any, name: str, lo: int = 1, hi: int | None = None) -> int:
    """``value`` as an int if it is an integer in ``[lo, hi]``, else a ValueError naming it."""
    return int(check_number(value, name, lo, hi, integer=True))


def check_positive(value: Any, name: str) -> float:
    """``value`` as a float if it is a finite number > 0, else a ValueError naming it."""
    return float(check_number(value, name, 0, open_low=True))


class BaseHMM:
    """Base of hhmm-gym's hidden Markov models (settings, checks, scoring, EM loop, sampling).

    Subclasses store their own settings in ``__init__`` after this one's (never checking), define
    the hooks named in the module docstring, and may override :meth:`fit` (``GaussianHMM`` runs a
    compiled loop).

    Parameters
    ----------
    n_states : int
        States (per chain, for a factorial model).
    topology : {"left-right", "ergodic"}
        ``"left-right"``: start in state 0 and move only forward (the primitives' topology);
        ``"ergodic"``: every transition allowed.
    min_covar : float
        Variance floor after each M-step.
    n_iter : int
        Most Baum-Welch iterations of :meth:`fit`.
    tol : float
        :meth:`fit` stops when the log-likelihood gains less than this.
    random_state : int, numpy.random.Generator or None
        Seeds the ``numpy.random.Generator`` of the initial parameters and of :meth:`sample`.

    Attributes
    ----------
    history_ : list of float
        Total training log-likelihood before each M-step of the last ``fit``.
    converged_ : bool
        Whether the last ``fit`` stopped because the gain fell below ``tol``.
    n_iter_ : int
        Iterations the last ``fit`` performed.
    """

    #: learned arrays, all set by ``fit`` (or by the user) before the model can score
    _learned: ClassVar[tuple[str, ...]] = ()
    #: the learned array whose axis gives the number of features, and that axis
    _features_at: ClassVar[tuple[str, int]] = ("means_", -1)
    #: the name under which LibraryConfig(model=...) picks this class (None: not a primitive model)
    primitive_model: ClassVar[str | None] = None

    n_states: int
    topology: str
    min_covar: float
    n_iter: int
    tol: float
    random_state: int | np.random.Generator | None

    def __init__(
        self,
        n_states: int,
        topology: str,
        min_covar: float,
        n_iter: int,
        tol: float,
        random_state: int | np.random.Generator | None,
    ) -> None:
        self.n_states, self.topology = n_states, topology
        self.min_covar, self.n_iter, self.tol = min_covar, n_iter, tol
        self.random_state = random_state
        self._forget()

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        name = cls.__dict__.get("primitive_model")
        if name is not None:
            PRIMITIVE_MODELS[name] = cls

    # ------------------------------------------------------------------ settings
    @classmethod
    def for_primitive(cls, config: Any, n_states: int) -> BaseHMM:
        """The untrained model of a primitive with ``n_states`` states under a library's ``config``."""
        raise NotImplementedError(f"{cls.__name__} is not a primitive model")

    @property
    def left_right(self) -> bool:
        """Whether the topology is left-right (start in state 0, move only forward)."""
        return self.topology == "left-right"

    def _check(self) -> None:
        """Validate the settings (called by ``fit``); a ValueError names the setting."""
        self.n_states = check_count(self.n_states, "n_states")
        check_choice(self.topology, "topology", TOPOLOGIES)
        self.min_covar = check_positive(self.min_covar, "min_covar")
        self.n_iter = check_count(self.n_iter, "n_iter", lo=0)
        if isinstance(self.tol, bool) or not isinstance(self.tol, (int, float)) or math.isnan(self.tol):
            raise ValueError(f"tol must be a number, got {self.tol!r}")
        rs = self.random_state
        if not (rs is None or isinstance(rs, np.random.Generator)):
            check_number(rs, "random_state (an int, a numpy Generator or None)", 0, integer=True)
        self._check_settings()

    def _check_settings(self) -> None:
        """A subclass's own settings (beside the shared ones)."""

    @staticmethod
    def _upgrade_saved(attrs: dict[str, Any]) -> dict[str, Any]:
        """A saved model's entries as today's attributes (its class's ``_saved.upgrade``).

        Files written before the shared base (learner format 2) name ``GMMHMM``'s and
        ``FactorialHMM``'s seed ``seed`` and their topology ``left_right`` (a bool), and a
        factorial model has no record of its last fit.
        """
        attrs = dict(attrs)
        if "seed" in attrs and "random_state" not in attrs:
            attrs["random_state"] = attrs.pop("seed")
        if isinstance(attrs.get("left_right"), bool) and "topology" not in attrs:
            attrs["topology"] = "left-right" if attrs.pop("left_right") else "ergodic"
        attrs.setdefault("history_", [])
        attrs.setdefault("converged_", False)
        attrs.setdefault("n_iter_", 0)
        return attrs

    def _forget(self) -> None:
        """No learned arrays and no record of a fit: the state of a new model."""
        for name in self._learned:
            setattr(self, name, None)
        self.history_: list[float] = []
        self.converged_ = False
        self.n_iter_ = 0

    def _rng(self) -> np.random.Generator:
        return np.random.default_rng(self.random_state)

    def _fresh(self) -> BaseHMM:
        """An unfitted model with the same settings (the constructor stores each under its own name)."""
        names = [p for p in inspect.signature(type(self).__init__).parameters if p != "self"]
        return type(self)(**{p: getattr(self, p) for p in names})

    # ------------------------------------------------------------------ learned state
    @property
    def is_fitted(self) -> bool:
        """Whether every learned array is set."""
        return all(getattr(self, a, None) is not None for a in self._learned)

    def _check_fitted(self) -> None:
        if not self.is_fitted:
            missing = [a for a in self._learned if getattr(self, a, None) is None]
            raise NotFittedError(
                f"the model has no parameters yet ({', '.join(missing)} not set): call fit first"
            )

    @property
    def n_features_(self) -> int | None:
        """K, the number of features (None before ``fit``)."""
        name, axis = self._features_at
        value = getattr(self, name, None)
        return None if value is None else int(np.shape(value)[axis])

    def _seqs(self, sequences, name: str = "sequences") -> list[np.ndarray]:
        """Checked float64 sequences, with the model's feature count once it has one."""
        return as_sequences(sequences, self.n_features_, name)

    # ------------------------------------------------------------------ scoring
    def _scorer(self) -> tuple[np.ndarray, np.ndarray, Callable[[np.ndarray], np.ndarray]]:
        """``(startprob (S,), transmat (S, S), log_emission)`` of the chain the forward pass runs on."""
        raise NotImplementedError

    def log_emission(self, X: np.ndarray) -> np.ndarray:
        """Log-density of each frame under each state of the chain, shape (T, S)."""
        self._check_fitted()
        return self._scorer()[2](self._seqs([X], "X")[0])

    def _log_likelihood(self, seqs: list[np.ndarray]) -> np.ndarray:
        pi, A, emission = self._scorer()  # once for all the sequences
        return np.array([forward(emission(x), pi, A)[1] for x in seqs])

    def log_likelihood(self, sequences: Sequence[np.ndarray] | np.ndarray) -> np.ndarray:
        """Log-likelihood of each sequence.

        Parameters
        ----------
        sequences : list of ndarray, each shape (T_i, K), or one (T, K) array

        Returns
        -------
        ndarray, shape (S,)
        """
        self._check_fitted()
        return self._log_likelihood(self._seqs(sequences))

    def log_likelihood_stacked(self, X: np.ndarray, offsets: np.ndarray) -> np.ndarray:
        """Log-likelihood of sequences stored one after another.

        Parameters
        ----------
        X : ndarray, shape (sum T_s, K)
            Finite float64 frames (checked once by the caller, not here).
        offsets : ndarray of int64, shape (S + 1,)
            Sequence s is ``X[offsets[s]:offsets[s + 1]]``; every one non-empty.

        Returns
        -------
        ndarray, shape (S,)
        """
        self._check_fitted()
        return self._log_likelihood([X[a:b] for a, b in zip(offsets[:-1], offsets[1:], strict=True)])

    def score(self, X: np.ndarray) -> float:
        """Log-likelihood of one sequence (or the sum over a list).

        Parameters
        ----------
        X : ndarray, shape (T, K), or list of such arrays
        """
        return float(np.sum(self.log_likelihood(X)))

    def expected_durations(self) -> np.ndarray:
        """Expected frames spent in each state per visit, ``1 / (1 - a_ii)``, shape (N,)."""
        self._check_fitted()
        return expected_durations(self.transmat_)

    # ------------------------------------------------------------------ learning
    def _init(self, seqs: list[np.ndarray]) -> None:
        raise NotImplementedError

    def em_step(self, sequences: Sequence[np.ndarray] | np.ndarray) -> float:
        """One Baum-Welch iteration from the current parameters; the log-likelihood before it."""
        raise NotImplementedError

    def fit(self, sequences: Sequence[np.ndarray] | np.ndarray) -> BaseHMM:
        """Baum-Welch from the current parameters (initialised from the data if there are none).

        Stops after ``n_iter`` iterations or when an iteration gains less than ``tol``.

        Parameters
        ----------
        sequences : list of ndarray, each shape (T_i, K), or one (T, K) array

        Returns
        -------
        self
        """
        self._check()
        seqs = self._seqs(sequences)
        if not self.is_fitted:
            self._init(seqs)
        self.history_: list[float] = []
        self.converged_ = False
        self.n_iter_ = 0
        prev = -np.inf
        for it in range(self.n_iter):
            ll = self.em_step(seqs)
            self.history_.append(float(ll))
            self.n_iter_ = it + 1
            if ll - prev < self.tol:
                self.converged_ = True
                break
            prev = ll
        return self

    def cross_validated_log_likelihood(
        self, sequences: Sequence[np.ndarray] | np.ndarray, folds: np.ndarray
    ) -> np.ndarray:
        """Each sequence's log-likelihood under a model of these settings fitted without its fold.

        For every fold, a new model with this one's settings (:meth:`_fresh`) is fitted, from
        the data as :meth:`fit` starts an unfitted model, on the other folds' sequences in their
        order, and scores the fold's. This model's own parameters are neither used nor changed.

        Parameters
        ----------
        sequences : list of ndarray, each shape (T_i, K), or one (T, K) array
        folds : array-like, shape (S,)
            The fold of each sequence (any labels ``np.unique`` can sort); at least two folds.

        Returns
        -------
        ndarray, shape (S,)

        Raises
        ------
        ValueError
            ``folds`` not one per sequence or a single fold; whatever :meth:`fit` raises.
        """
        self._check()
        seqs, codes, n_folds = self._folds(sequences, folds)
        return self._fold_by_fold(seqs, codes, n_folds)

    def _folds(self, sequences, folds) -> tuple[list[np.ndarray], np.ndarray, int]:
        """Checked sequences, each one's fold as 0..F-1, and F (at least 2)."""
        seqs = as_sequences(sequences, n_features=None, name="sequences")
        folds = np.asarray(folds)
        if folds.shape != (len(seqs),):
            raise ValueError(f"folds must have one entry per sequence ({len(seqs)}), got shape {folds.shape}")
        names, codes = np.unique(folds, return_inverse=True)
        if len(names) < 2:
            raise ValueError("cross-validation needs at least two folds; got one")
        return seqs, codes, len(names)

    def _fold_by_fold(self, seqs: list[np.ndarray], codes: np.ndarray, n_folds: int) -> np.ndarray:
        """:meth:`cross_validated_log_likelihood`, one fresh model fitted per fold."""
        out = np.empty(len(seqs))
        for f in range(n_folds):
            m = self._fresh().fit([x for x, k in zip(seqs, codes, strict=True) if k != f])
            idx = np.flatnonzero(codes == f)
            out[idx] = m.log_likelihood([seqs[i] for i in idx])
        return out

    # ------------------------------------------------------------------ generation
    def _draw(self, states: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Frames drawn given the chain's state path ``states`` (T,), shape (T, K)."""
        raise NotImplementedError

    def sample(
        self, n_frames: int, random_state: int | np.random.Generator | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Draw a sequence from the model.

        Parameters
        ----------
        n_frames : int
        random_state : int, Generator or None
            Defaults to the model's own ``random_state``.

        Returns
        -------
        X : ndarray, shape (n_frames, K)
        states : ndarray of int, shape (n_frames,)
            The chain's states (a factorial model's joint states).
        """
        self._check_fitted()
        if int(n_frames) < 1:
            raise ValueError(f"n_frames must be >= 1, got {n_frames}")
        rng = np.random.default_rng(self.random_state if random_state is None else random_state)
        pi, A, _ = self._scorer()
        S = len(pi)
        cum_start = np.cumsum(pi)
        cum_trans = np.cumsum(A, axis=1)
        u = rng.random(n_frames)
        states = np.empty(n_frames, dtype=np.intp)
        states[0] = min(int(np.searchsorted(cum_start, u[0] * cum_start[-1], side="right")), S - 1)
        for t in range(1, n_frames):
            row = cum_trans[states[t - 1]]
            states[t] = min(int(np.searchsorted(row, u[t] * row[-1], side="right")), S - 1)
        return self._draw(states, rng), states
