"""The movement in progress, frame by frame: a forward filter over every primitive's states.

The library recognises a segment once the segmenter has closed it, seconds after it ended.
:class:`OnlineRecognizer` names the movement while it happens: the primitives' HMMs are joined
into one network (a primitive's final state may hand over to the first states of any primitive,
its own included), and the forward procedure runs on it as frames arrive, each frame encoded as
the library encodes a segment, the direction of movement from the frames before it only. The
label of a frame is the primitive with the most filtered probability,
``argmax_k sum_s P(primitive k, state s | frames up to t)``; the segment's own recognition when it
closes is the revised label (``IncrementalHHMMLearner.segments``).

The hand-over from a primitive's final state has the rate that makes the final state last as long
as the primitive's states do on average (its exemplars' mean length over its state count); where
it goes is uniform over the primitives, or leans on the upper HMM's trained rows
(``upper_weight``). A small ``restart`` probability per frame lets the filter leave a primitive
that the person abandoned halfway.
"""

from __future__ import annotations

import numpy as np

from .. import backend, state_checks
from ..saving import Saved
from ..validation import check_number

UNKNOWN = -1  # a frame's label while no primitive exists


def _span(library) -> int:
    """Frames back to the one a frame's direction of movement is taken from (the library's
    ``velocity_window``, one-sided: the half the segment's central difference reaches back)."""
    return max(1, int(round(library.config.velocity_window * library.rate / 2)))


class OnlineRecognizer:
    """Per-frame labels of the movement in progress, from a forward filter over the primitives.

    Parameters
    ----------
    restart : float
        Probability per frame that a new primitive starts without the last one ending (0 to 1).
    upper_weight : float
        Weight of the upper HMM's trained row in where a primitive hands over to (0: uniform).

    Attributes
    ----------
    labels : ndarray of int32, shape (n_frames,)
        The label of every frame filtered (:data:`UNKNOWN` before the first primitive).
    """

    # what a learner file holds of it (hhmm_gym.saving)
    _saved = Saved(
        attributes={"restart", "upper_weight", "_labels", "_n", "_alpha", "_n_states", "_recent"},
        caches={"_net", "_parts"},
        check=state_checks.online_state,
        restore=lambda r: setattr(r, "_net", None),
    )

    def __init__(self, restart: float = 1e-3, upper_weight: float = 0.0) -> None:
        check_number(restart, "OnlineRecognizer.restart", 0, 1)
        check_number(upper_weight, "OnlineRecognizer.upper_weight", 0, 1)
        self.restart = float(restart)
        self.upper_weight = float(upper_weight)
        self._labels = np.zeros(1024, dtype=np.int32)
        self._n = 0
        self._alpha = np.zeros((0, 0))  # (M, Nmax): filtered probability of each primitive's states
        self._n_states: list[int] = []  # each primitive's chain length in _alpha
        self._recent: list[np.ndarray] = []  # the last pose frames, for the direction of movement
        self._net: _Network | None = None

    @property
    def labels(self) -> np.ndarray:
        return self._labels[: self._n]

    @property
    def label(self) -> int:
        """The last frame's label."""
        return int(self._labels[self._n - 1]) if self._n else UNKNOWN

    def posterior(self) -> np.ndarray:
        """The filtered probability of each primitive after the last frame, shape (M,)."""
        return self._alpha.sum(1)

    # ------------------------------------------------------------------ stream
    def step(self, library, x: np.ndarray, upper=None, upper_version: int = 0) -> int:
        """Filter one more frame.

        Parameters
        ----------
        library : PrimitiveLibrary
        x : ndarray, shape (K,)
            The frame's pose features, already checked (finite, the library's width).
        upper : UpperHMM, optional
            Where a primitive hands over to, with ``upper_weight`` > 0.
        upper_version : int
            Changes whenever ``upper`` was trained (the network is built again).

        Returns
        -------
        int
            The frame's label: a primitive id, or :data:`UNKNOWN`.
        """
        recent = self._recent
        recent.append(x)
        del recent[: -(_span(library) + 1)]
        label = UNKNOWN
        if library.n_primitives:
            net = self._network(library, upper, upper_version)
            label = net.step(self._alpha, net.encode(recent), self.restart)
        self._append(label, 1)
        return label

    def skip(self, n: int) -> None:
        """Label ``n`` frames :data:`UNKNOWN` unseen (frames watched before the recognizer was)."""
        self._append(UNKNOWN, n)

    def _append(self, label: int, n: int) -> None:
        """``n`` more frames labelled ``label`` (the label array doubles when full)."""
        while self._n + n > len(self._labels):
            self._labels = np.concatenate([self._labels, np.zeros_like(self._labels)])
        self._labels[self._n : self._n + n] = label
        self._n += n

    def renumber(self, keep: int, drop: int) -> None:
        """Primitive ``drop`` was merged into ``keep``; ids above ``drop`` shift down, past labels too."""
        lab = self._labels[: self._n]
        lab[lab == drop] = keep
        lab[lab > drop] -= 1
        if drop < len(self._n_states):
            if keep < len(self._n_states) and self._n_states[keep] == self._n_states[drop]:
                self._alpha[keep] += self._alpha[drop]
            self._alpha = np.delete(self._alpha, drop, axis=0)
            del self._n_states[drop]
        self._net = None
        self.__dict__.pop("_parts", None)  # kept by primitive id

    # ------------------------------------------------------------------ network
    def _network(self, library, upper, upper_version: int) -> _Network:
        bank = library.model_bank()  # a new bank: the primitives changed
        weight = self.upper_weight if upper is not None else 0.0
        version = upper_version if weight else 0
        net = self._net
        if net is None or net.bank is not bank or net.upper_version != version:
            parts = self.__dict__.setdefault("_parts", {})
            self._net = net = _Network(library, bank, upper, weight, parts)
            net.upper_version = version
            self._carry_over(net)
        return net

    def _carry_over(self, net: _Network) -> None:
        """The filtered probabilities laid out as the new network's (M, Nmax).

        A primitive whose chain changed length restarts from its first states with the
        probability it had; a new one starts with none, until the frames find it.
        """
        M, N = net.start.shape
        out = np.zeros((M, N))
        for k, n in enumerate(net.n_states):
            if k < len(self._n_states):
                a = self._alpha[k, : self._n_states[k]]
                out[k, :n] = a if len(a) == n else a.sum() * net.start[k, :n]
        total = out.sum()
        self._alpha = out / total if total > 0 else net.start / M
        self._n_states = list(net.n_states)


def _chain(node, kept: dict) -> tuple:
    """``(start, trans, leave, log_emission)`` of a primitive's chain in the network.

    ``trans`` has the hand-over taken out of its rows. Kept in ``kept`` by node id while the node
    keeps its model and exemplars (most of a network is the same primitives as the last one).
    """
    model = node.model
    key = (len(node.exemplars), sum(len(e.frames) for e in node.exemplars))
    hit = kept.get(node.id)
    if hit is not None and hit[0] is model and hit[1] == key:
        return hit[2]
    pi, A, emission = model._scorer()
    n = len(pi)
    length = key[1] / key[0] if key[0] else n
    final = np.flatnonzero(np.isclose(np.diag(A), 1.0))
    leave = np.zeros(n)
    if len(final):  # left-right: the final state lasts as long as an average state
        leave[final] = min(1.0, model.n_states / max(length, 1.0))
    else:  # ergodic: once per exemplar's length, from anywhere
        leave[:] = 1.0 / max(length, 1.0)
    chain = (pi, A * (1.0 - leave)[:, None], leave, emission)
    kept[node.id] = (model, key, chain)
    return chain


class _Network:
    """The primitives' chains as one padded network, for one state of the library (a cache).

    Attributes
    ----------
    n_states : ndarray of int64, shape (M,)
        Each primitive's chain length.
    start : ndarray, shape (M, Nmax)
        Each chain's start distribution (0 on padding).
    trans : ndarray, shape (M, Nmax, Nmax)
        Within-chain transitions, with the probability of handing over taken out of the rows.
    leave : ndarray, shape (M, Nmax)
        Probability of handing over from each state.
    switch : ndarray, shape (M, M)
        Where a hand-over goes: row k, the next primitive after k.
    """

    def __init__(self, library, bank, upper, weight: float, parts: dict | None = None) -> None:
        self.bank = bank
        self.upper_version = 0
        self.span = _span(library)
        self.rate = library.rate
        self.library = library
        kept = parts if parts is not None else {}
        chains = [_chain(library.nodes_[p], kept) for p in library.primitives]
        self.n_states = np.array([len(c[0]) for c in chains], dtype=np.int64)
        M, N = len(chains), int(self.n_states.max())
        self.start = np.zeros((M, N))
        self.trans = np.zeros((M, N, N))
        self.leave = np.zeros((M, N))
        for k, (pi, A, leave, _) in enumerate(chains):
            n = len(pi)
            self.start[k, :n] = pi
            self.trans[k, :n, :n] = A
            self.leave[k, :n] = leave
        self.switch = np.full((M, M), 1.0 / M)
        if weight > 0 and upper is not None and upper.n_states >= M:
            A, trained = upper.transmat_[:M, :M], upper.trained_[:M]
            rows = A / np.maximum(A.sum(1, keepdims=True), 1e-300)
            self.switch[trained] = (1 - weight) * self.switch[trained] + weight * rows[trained]
        self.emissions = [c[3] for c in chains]
        self._log_b = np.full((M, N), -np.inf)  # padding stays -inf: only real states are written

    def encode(self, recent: list[np.ndarray]) -> np.ndarray:
        """The newest frame as the library observes it, shape (D,): the last row of
        ``library.observation(recent)`` (its direction of movement one-sided, from the frames
        before), worked out for that row alone."""
        cfg = self.library.config
        x = recent[-1]
        w = self.library.pose_weights(len(x))
        xw = x if w is None else x * w
        if cfg.direction_scale == 0:
            return xw
        if len(recent) < 2:
            return np.concatenate([xw, np.zeros_like(xw)])
        back = min(self.span, len(recent) - 1)
        prev = recent[-1 - back] if w is None else recent[-1 - back] * w
        v = (xw - prev) * (self.rate / back)
        norm = np.sqrt(v @ v) + cfg.direction_speed * np.sqrt(len(x))
        return np.concatenate([xw, v * (cfg.direction_scale / norm)])

    def log_emission(self, z: np.ndarray) -> np.ndarray:
        """Log-density of one encoded frame under every state, shape (M, Nmax); -inf on padding."""
        out = self._log_b
        if hasattr(self.bank, "frame_log_emission"):  # a ModelBank: every Gaussian model at once
            return self.bank.frame_log_emission(z, out)
        for k, e in enumerate(self.emissions):
            out[k, : self.n_states[k]] = e(z[None])[0]
        return out

    def step(self, alpha: np.ndarray, z: np.ndarray, restart: float) -> int:
        """One forward step on frame ``z``, ``alpha`` (M, Nmax) updated in place; the best primitive."""
        log_b = self.log_emission(z)
        args = (alpha, log_b, self.trans, self.leave, self.switch, self.start, self.n_states, restart)
        if backend.compiled():
            return backend.compiled_module("hhmm_gym.hmm.kernels").network_step(*args)
        return self.step_numpy(*args)

    @staticmethod
    def step_numpy(alpha, log_b, trans, leave, switch, start, n_states, restart) -> int:
        """:func:`hhmm_gym.hmm.kernels.network_step` in numpy (the reference)."""
        M = len(alpha)
        stay = np.einsum("kn,knm->km", alpha, trans)
        handed = (alpha * leave).sum(1) @ switch  # (M,)
        pred = (1.0 - restart) * (stay + handed[:, None] * start) + (restart / M) * start
        b = np.exp(log_b - log_b.max())
        new = pred * b
        total = new.sum()
        if not total > 0:  # nothing reachable explains the frame: start afresh on it
            new = start * b
            total = new.sum()
        if not total > 0:  # no first state explains it either: the states that do, wherever they are
            new = b
            total = new.sum()
        alpha[:] = new / total
        return int(np.argmax(alpha.sum(1)))
