"""Compiled (numba) per-frame loops of the online segmenter, and of the learner's bookkeeping.

Above the usual 400 lines on purpose: the compiled loops share their small helpers and each has
a pure-Python twin elsewhere that the tests compare bit for bit; kept together, a change to one
loop is checked against the others it feeds.

* :func:`window_push`: a step of the window-density distances, the twin of
  :meth:`hhmm_gym.segmentation.windows.WindowDistanceStream.push`'s numpy code;
* :func:`frame_signal`: velocity, compression, delay embedding and joint speed
  of a new frame, the twin of :meth:`hhmm_gym.segmentation.OnlineSegmenter.push`'s
  numpy code (bitwise: numpy's summation order is kept);
* :func:`viterbi_step` and :func:`viterbi_earliest`: a step of
  :class:`hhmm_gym.segmentation.viterbi.SwitchViterbi` and the walks over its
  paths, the twins of its pure-Python reference; :func:`window_viterbi_step`
  the two steps in one call;
* :func:`within`, :func:`mean_squares`, :func:`window_match` and
  :func:`predict_pose`: a frame's value check, the learner's prediction
  errors, its match of the recent frames against the primitives' paths, and
  its prediction's arithmetic.

The numpy and Python code stays the reference (the tests check both give
the same results); which one runs is chosen in :mod:`hhmm_gym.backend`.
Compiled on first use and cached on disk.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Reassociation lets the compiler vectorise sums (as in hmm.kernels); inf and NaN keep their meaning.
_FAST = {"reassoc", "contract"}


@njit(cache=True, nogil=True, fastmath=_FAST)
def window_push(
    y: np.ndarray,
    ys: np.ndarray,
    kmat: np.ndarray,
    r: np.ndarray,
    selfs: np.ndarray,
    t: int,
    window: int,
    horizon: int,
    inv: float,
    d: np.ndarray,
) -> int:  # pragma: no cover - compiled
    """One step of the Kohlmorgen-Lemm window distances, in place on the ring buffers.

    The compiled twin of
    :meth:`hhmm_gym.segmentation.windows.WindowDistanceStream.push` (same
    buffers, same arithmetic): ``ys`` (B, D) the ring of embedded vectors,
    ``kmat`` (B, B) the kernel values between them, ``r`` (B,) the running
    sums ``sum_{b<W} k(y_i, y_{t-b})`` and ``selfs`` (B,) the stored
    ``S(s, s)``; ``t`` is the index of the new vector ``y`` (D,). The
    distances are written to ``d``, of shape ``(t - first + 1,)`` (``(0,)``
    until a full window has arrived), which the caller allocates: an array
    made here would cost more to hand back to Python than the step itself.

    Returns
    -------
    first : int
        Oldest live state, -1 until a full window has arrived; -2 (nothing
        done) if ``d`` has another length.
    """
    W = window
    B, D = ys.shape
    if d.shape[0] != (t - max(W - 1, t - horizon) + 1 if t >= W - 1 else 0):
        return -2
    slot = t % B
    for c in range(D):
        ys[slot, c] = y[c]
    k = np.empty(B)
    for i in range(B):
        acc = 0.0
        for c in range(D):
            e = ys[i, c] - y[c]
            acc += e * e
        k[i] = math.exp(-acc * inv)
    if t < B - 1:
        for i in range(t + 1, B):
            k[i] = 0.0
    for i in range(B):
        kmat[slot, i] = k[i]
        kmat[i, slot] = k[i]
    if t >= W:
        old = (t - W) % B
        for i in range(B):
            r[i] += k[i] - kmat[i, old]
    else:
        for i in range(B):
            r[i] += k[i]
    if t % B == B - 1:  # refresh once per lap: no drift on endless streams
        for i in range(B):
            acc = 0.0
            for j in range(t - W + 1, t + 1):
                acc += kmat[i, j % B]
            r[i] = acc
    else:
        acc = 0.0
        for j in range(t - min(W, t + 1) + 1, t + 1):
            acc += k[j % B]
        r[slot] = acc
    if t < W - 1:
        return -1
    first = max(W - 1, t - horizon)
    n = t - first + 1
    cs = np.empty(n + W)
    cs[0] = 0.0
    for j in range(n + W - 1):
        cs[j + 1] = cs[j] + r[(first - W + 1 + j) % B]
    s_tt = cs[n + W - 1] - cs[n - 1]
    selfs[slot] = s_tt
    for j in range(n):
        cross = cs[j + W] - cs[j]
        v = (selfs[(first + j) % B] + s_tt - 2.0 * cross) / (W * W)
        d[j] = v if v > 0.0 else 0.0
    d[n - 1] = 0.0
    return first


# ----------------------------------------------------------------------------- numpy's sums
@njit(cache=True, nogil=True)
def _block_sum(a: np.ndarray, lo: int, n: int) -> float:  # pragma: no cover - compiled
    """numpy's sum of ``a[lo:lo + n]`` for ``n <= 128``: eight partial sums, then the rest in turn."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[lo + i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    end = n - n % 8
    while i < end:
        j = lo + i
        r0 += a[j]
        r1 += a[j + 1]
        r2 += a[j + 2]
        r3 += a[j + 3]
        r4 += a[j + 4]
        r5 += a[j + 5]
        r6 += a[j + 6]
        r7 += a[j + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@njit(cache=True, nogil=True)
def _pairwise_sum(a: np.ndarray, lo: int, n: int) -> float:  # pragma: no cover - compiled
    """``a[lo:lo + n].sum()`` in numpy's own order (pairwise over blocks of at most 128).

    The per-frame signal is compiled, but its values must be bitwise what
    numpy's ``np.mean`` gives: the window distances, and through them the
    boundaries, are computed from them (tested against ``np.sum``). numpy
    halves a longer run (the first half a multiple of 8) and adds the two
    sums; the halving is walked with an explicit stack (a recursive compiled
    function does not load back from numba's cache).
    """
    if n <= 128:
        return _block_sum(a, lo, n)
    depth = 2 * (int(math.log2(n)) + 2)  # pending halves: at most two per level
    starts = np.empty(depth, np.int64)
    sizes = np.empty(depth, np.int64)
    stage = np.empty(depth, np.int64)  # 0: split, 1: first half summed, 2: both summed
    sums = np.empty(depth)
    top, done = 0, 0
    starts[0], sizes[0], stage[0] = lo, n, 0
    while top >= 0:
        m = sizes[top]
        if m <= 128:
            sums[done] = _block_sum(a, starts[top], m)
            done += 1
            top -= 1
            continue
        half = m // 2
        half -= half % 8
        if stage[top] == 2:  # both halves summed: combine them, in that order
            sums[done - 2] = sums[done - 2] + sums[done - 1]
            done -= 1
            top -= 1
            continue
        first = stage[top] == 0
        stage[top] += 1
        top += 1
        starts[top] = starts[top - 1] if first else starts[top - 1] + half
        sizes[top] = half if first else m - half
        stage[top] = 0
    return sums[0]


@njit(cache=True, nogil=True)
def numpy_sum(a: np.ndarray) -> float:  # pragma: no cover - compiled
    """``np.sum(a)`` of a 1-D float64 array, bitwise (the order of :func:`_pairwise_sum`)."""
    return _pairwise_sum(a, 0, a.shape[0])


@njit(cache=True, nogil=True)
def _rms(v: np.ndarray) -> float:  # pragma: no cover - compiled
    """``np.sqrt(np.mean(v * v))``, bitwise."""
    n = v.shape[0]
    sq = np.empty(n)
    for i in range(n):
        sq[i] = v[i] * v[i]
    return math.sqrt(_pairwise_sum(sq, 0, n) / n)


# ------------------------------------------------------------------------- the frame checks
@njit(cache=True, nogil=True)
def within(x: np.ndarray, limit: float) -> bool:  # pragma: no cover - compiled
    """Whether every value of ``x`` (1-D) is a number within ``+-limit`` (NaN and inf are not)."""
    for i in range(x.shape[0]):
        if not abs(x[i]) <= limit:
            return False
    return True


# ---------------------------------------------------------------------- the per-frame signal
@njit(cache=True, nogil=True)
def frame_signal(
    x: np.ndarray,
    x_lag: np.ndarray,
    x_lo: np.ndarray,
    zring: np.ndarray,
    scales: np.ndarray,
    lags: np.ndarray,
    f: int,
    z: np.ndarray,
    y: np.ndarray,
) -> float:  # pragma: no cover - compiled
    """What :meth:`~hhmm_gym.segmentation.OnlineSegmenter.push` computes from frame ``f``.

    The compiled twin of its numpy code (:func:`~hhmm_gym.segmentation.signal.compress`,
    the delay embedding, :func:`~hhmm_gym.segmentation.signal.speed_between`), bitwise.

    Parameters
    ----------
    x : ndarray, shape (D,)
        Frame ``f``.
    x_lag : ndarray, shape (D,)
        Frame ``f - velocity_lag`` (read only from frame ``velocity_lag`` on).
    x_lo : ndarray, shape (D,)
        Frame ``max(0, f - 2 smooth_half)``, the start of the speed span that ends at ``f``.
    zring : ndarray, shape ((m - 1) lag + 1, Z)
        The signal of the last frames, frame ``g`` in row ``g % len(zring)``; row ``f % len(zring)``
        is written here.
    scales : ndarray, shape (4,)
        ``rate / velocity_lag``, ``direction_speed`` (0 for None: no compression),
        ``position_weight``, ``rate``.
    lags : ndarray of int64, shape (4,)
        ``velocity_lag``, ``embed_lag``, ``embed_dim``, ``smooth_half``.
    f : int
    z : ndarray, shape (Z,)
        Written: the signal of frame ``f``, the (compressed) velocity after the weighted pose if
        any (``Z`` is ``2 D`` with a pose weight, else ``D``).
    y : ndarray, shape (m Z,)
        Written from frame ``first_embedded`` on: the embedded vector ``[z_f, z_{f - lag}, ...]``.
        (The caller allocates both: arrays made here would cost more to hand back than the step.)

    Returns
    -------
    float
        The joint speed of frame ``f - smooth_half`` (0 before it exists).
    """
    D = x.shape[0]
    v_lag, e_lag, m, half = lags[0], lags[1], lags[2], lags[3]
    weight = scales[2]
    at = D if weight > 0.0 else 0  # where the velocity starts in z
    if f >= v_lag:
        for i in range(D):
            z[at + i] = (x[i] - x_lag[i]) * scales[0]
    else:
        for i in range(D):
            z[at + i] = 0.0
    if scales[1] > 0.0:
        den = _rms(z[at:]) + scales[1]
        for i in range(D):
            z[at + i] = z[at + i] / den
    if weight > 0.0:
        for i in range(D):
            z[i] = weight * x[i]
    Z, L = z.shape[0], zring.shape[0]
    zring[f % L, :] = z
    if f >= v_lag + (m - 1) * e_lag:
        for j in range(m):
            row = (f - j * e_lag) % L
            for i in range(Z):
                y[j * Z + i] = zring[row, i]
    g = f - half
    speed = 0.0
    if g >= 0:
        span = f - max(0, g - half)
        if span > 0:
            sc = scales[3] / span
            u = np.empty(D)
            for i in range(D):
                u[i] = (x[i] - x_lo[i]) * sc
            speed = _rms(u)
    return speed


# --------------------------------------------------------------------- the online Viterbi
@njit(cache=True, nogil=True)
def viterbi_step(
    cost: np.ndarray,
    tau: np.ndarray,
    drop: int,
    d: np.ndarray,
    switch_cost: float,
    t: int,
    links: np.ndarray,
    base: int,
    root: int,
    c_new: np.ndarray,
    t_new: np.ndarray,
) -> tuple[int, int, int]:  # pragma: no cover - compiled
    """One step of :class:`~hhmm_gym.segmentation.viterbi.SwitchViterbi` up to what it settles.

    The compiled twin of ``SwitchViterbi._step_reference`` and of the walks in ``_settle`` and
    ``earliest_open``: the recursion over the live states, the new node's parent, the deepest
    common ancestor of the states that can stay, and the earliest open node.

    Parameters
    ----------
    cost, tau : ndarray, shape (n_old,)
        The live states at ``t - 1``: cost (normalised) and switch time.
    drop : int
        Oldest states that leave; ``n_old - drop + 1 == len(d)`` (the caller checks).
    d : ndarray, shape (n,)
        Distances from the states at ``t`` to the newest moment.
    switch_cost : float
    t : int
    links : ndarray of int64
        ``links[k - base]`` is the parent of node ``k`` for ``root < k < t``; the parent of
        ``t`` is written at ``t - base`` (the caller makes room).
    base, root : int
        ``base <= root + 1``.
    c_new, t_new : ndarray, shape (n,)
        Written: cost and switch time of the live states at ``t`` (allocated by the caller:
        arrays made here would cost more to hand back than the step).

    Returns
    -------
    parent : int
        The switch time of the best state at ``t``.
    lca : int
        The deepest common ancestor of the switch times of the states within C of the best
        (the root if nothing settles); -2 if a walk would leave the nodes after the root,
        which the caller's reference walk handles (and refuses) as before.
    earliest : int
        :meth:`~hhmm_gym.segmentation.viterbi.SwitchViterbi.earliest_open` if the root stays
        (``lca == root``); -2 otherwise.
    """
    n = d.shape[0]
    for j in range(n - 1):
        c = cost[drop + j]
        if switch_cost < c:  # o(t-1) = 0 after normalisation; ties stay
            c_new[j] = switch_cost + d[j]
            t_new[j] = t - 1
        else:
            c_new[j] = c + d[j]
            t_new[j] = tau[drop + j]
    c_new[n - 1] = switch_cost + d[n - 1]
    t_new[n - 1] = t - 1
    b = 0
    for j in range(n):  # np.argmin: the first least value, or the first NaN
        if np.isnan(c_new[j]):
            b = j
            break
        if c_new[j] < c_new[b]:
            b = j
    least = c_new[b]
    for j in range(n):
        c_new[j] -= least
    parent = t_new[b]
    links[t - base] = parent
    # states that can stay: mark their switch times among the nodes root .. t
    span = t - root + 1
    member = np.zeros(span, np.bool_)
    count, top = 0, root
    for j in range(n):
        if c_new[j] <= switch_cost:
            node = t_new[j]
            if node < root or node > t:
                return parent, -2, -2
            if not member[node - root]:
                member[node - root] = True
                count += 1
                top = max(top, node)
    if count == 0:
        return parent, -2, -2
    # deepest common ancestor: replace the latest member by its parent until one is left (the
    # heap walk of the reference; a parent is always earlier, so a downward scan pops in order)
    node = top
    while count > 1:
        while not member[node - root]:
            node -= 1
        member[node - root] = False
        count -= 1
        p = links[node - base]
        if p < root or p >= node:
            return parent, -2, -2
        if not member[p - root]:
            member[p - root] = True
            count += 1
        node -= 1
    while not member[node - root]:
        node -= 1
    lca = node
    if lca != root:
        return parent, lca, -2
    return parent, lca, _earliest(c_new, t_new, switch_cost, links, base, root, t)


@njit(cache=True, nogil=True)
def window_viterbi_step(
    push: tuple,
    cost: np.ndarray,
    tau: np.ndarray,
    drop: int,
    switch_cost: float,
    links: np.ndarray,
    base: int,
    root: int,
    c_new: np.ndarray,
    t_new: np.ndarray,
) -> tuple[int, int, int, int]:  # pragma: no cover - compiled
    """:func:`window_push` then :func:`viterbi_step` on its distances, in one call from Python.

    The segmenter's step once both are running: ``push`` is :func:`window_push`'s arguments
    (:meth:`~hhmm_gym.segmentation.windows.WindowDistanceStream.push_args`), whose distances
    ``d`` (a scratch buffer, its last entry) never go back to Python; the others are
    :func:`viterbi_step`'s but for those two. The caller has checked what each of them needs (a
    full window: ``first`` is never -1).

    Returns
    -------
    first, parent, lca, earliest : int
    """
    first = window_push(*push)
    if first < 0:
        return first, -1, -2, -2
    d, t = push[9], push[5]  # window_push's d and t (WindowDistanceStream.push_args' order)
    parent, lca, earliest = viterbi_step(cost, tau, drop, d, switch_cost, t, links, base, root, c_new, t_new)
    return first, parent, lca, earliest


@njit(cache=True, nogil=True)
def _earliest(
    cost: np.ndarray, tau: np.ndarray, switch_cost: float, links: np.ndarray, base: int, root: int, t: int
) -> int:  # pragma: no cover - compiled
    """The first node after the root on the path of each state within C of the best: the least one.

    ``t - 1`` if there is none; -2 if a walk would leave the stored nodes.
    """
    out = t - 1
    seen = np.zeros(t - root + 1, np.bool_)  # paths merge: walk each node once
    for j in range(cost.shape[0]):
        if not cost[j] <= switch_cost:
            continue
        node = tau[j]
        if node > t:
            return -2
        while node > root and not seen[node - root]:
            p = links[node - base]
            if p >= node:
                return -2
            if p <= root:
                out = min(out, node)
                break
            seen[node - root] = True
            node = p
    return out


@njit(cache=True, nogil=True)
def viterbi_earliest(
    cost: np.ndarray, tau: np.ndarray, switch_cost: float, links: np.ndarray, base: int, root: int, t: int
) -> int:  # pragma: no cover - compiled
    """:meth:`~hhmm_gym.segmentation.viterbi.SwitchViterbi.earliest_open` on the stored links.

    The arguments are those of :func:`viterbi_step` after its step (``cost`` and ``tau`` of the
    states at ``t``); -2 if a walk would leave the stored nodes.
    """
    return _earliest(cost, tau, switch_cost, links, base, root, t)


# ------------------------------------------------------------------ the learner's bookkeeping
@njit(cache=True, nogil=True)
def mean_squares(
    x: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray
) -> tuple[float, float, float]:  # pragma: no cover - compiled
    """``(d @ d) / len(d)`` for ``d = a - x``, ``b - x`` and ``c - x``: three predictions' errors.

    The dot products are BLAS's, as in numpy's ``d @ d``.
    """
    n = x.shape[0]
    d = np.empty(n)
    out = np.empty(3)
    for k, p in enumerate((a, b, c)):
        for i in range(n):
            d[i] = p[i] - x[i]
        out[k] = np.dot(d, d) / n
    return out[0], out[1], out[2]


@njit(cache=True, nogil=True, fastmath=_FAST)
def window_match(
    errors: np.ndarray,
    rows: np.ndarray,
    count: int,
    shift: bool,
    fill_from: int,
    paths: np.ndarray,
    offsets: np.ndarray,
) -> tuple[int, int]:  # pragma: no cover - compiled
    """The path and phase whose window best matches the recent frames (mean squared error).

    What :func:`best_window_match` finds, from squared
    errors between each recent frame and each path frame that are kept from
    one frame to the next: a new frame costs one row of them, not the whole
    window again.

    Parameters
    ----------
    errors : ndarray, shape (w, N)
        ``errors[r, j] = sum_c (paths[j, c] - rows[r, c])**2``, rows aligned with ``rows``; the
        rows above ``fill_from`` are kept from an earlier call (after the shift).
    rows : ndarray, shape (w, D)
        The recent frames, oldest first, in the last ``count`` rows.
    count : int
        Rows in use.
    shift : bool
        Move every row of ``errors`` up by one first (each frame moved up one row: a new one
        came in the last).
    fill_from : int
        Work the errors out for rows ``fill_from .. w - 1``.
    paths, offsets
        As :func:`best_window_match` takes them (``paths`` (N, D)).

    Returns
    -------
    p, k : int
        As :func:`best_window_match` gives them: the best path and phase.
    """
    w, N = errors.shape
    if shift:
        for r in range(w - 1):
            for j in range(N):
                errors[r, j] = errors[r + 1, j]
    _fill_errors(errors, rows, fill_from, paths)
    p, k, _ = _best_phase(errors, count, offsets, rows.shape[1])
    return p, k


@njit(cache=True, nogil=True, fastmath=_FAST)
def best_window_match(
    recent: np.ndarray, paths: np.ndarray, offsets: np.ndarray
) -> tuple[int, int, float]:  # pragma: no cover - compiled
    """The path and phase whose window best matches the recent frames (mean squared error).

    Parameters
    ----------
    recent : ndarray, shape (R, D)
        The last R observed frames, oldest first.
    paths : ndarray, shape (sum L_p, D)
        P trajectories one after another; path p is ``paths[offsets[p]:offsets[p + 1]]``.
    offsets : ndarray of int64, shape (P + 1,)

    Returns
    -------
    p : int
        The best path (the first one on a tie).
    k : int
        The index in path p of the frame matched with the newest recent frame.
    d : float
        Its mean squared error over the ``min(R, L_p)`` matched frames.
    """
    errors = np.empty((recent.shape[0], paths.shape[0]))
    _fill_errors(errors, recent, 0, paths)
    return _best_phase(errors, recent.shape[0], offsets, recent.shape[1])


@njit(cache=True, nogil=True, fastmath=_FAST)
def _fill_errors(
    errors: np.ndarray, rows: np.ndarray, fill_from: int, paths: np.ndarray
) -> None:  # pragma: no cover - compiled
    """``errors[r, j] = sum_c (paths[j, c] - rows[r, c])**2`` for the rows from ``fill_from`` on."""
    N, D = paths.shape
    for r in range(fill_from, errors.shape[0]):
        for j in range(N):
            acc = 0.0
            for c in range(D):
                e = paths[j, c] - rows[r, c]
                acc += e * e
            errors[r, j] = acc


@njit(cache=True, nogil=True, fastmath=_FAST)
def _best_phase(
    errors: np.ndarray, count: int, offsets: np.ndarray, D: int
) -> tuple[int, int, float]:  # pragma: no cover - compiled
    """The best (path, phase, mean squared error) from the squared errors of the last ``count`` rows."""
    w = errors.shape[0]
    best_d = np.inf
    best_p, best_k = -1, 0
    for p in range(offsets.shape[0] - 1):
        a, L = offsets[p], offsets[p + 1] - offsets[p]
        n = min(count, L)
        r0 = w - n
        for s in range(L - n + 1):
            acc = 0.0
            for i in range(n):
                acc += errors[r0 + i, a + s + i]
            d = acc / (n * D)
            if d < best_d:
                best_d, best_p, best_k = d, p, s + n - 1
    return best_p, best_k, best_d


@njit(cache=True, nogil=True)
def predict_pose(
    x: np.ndarray,
    before: np.ndarray,
    steady: bool,
    horizon: float,
    path: np.ndarray,
    to: int,
    at: int,
    successor: np.ndarray,
    then: int,
    start: int,
    mode: int,
    pred: np.ndarray,
    velocity: np.ndarray,
) -> None:  # pragma: no cover - compiled
    """The arithmetic of :meth:`hhmm_gym.IncrementalHHMMLearner.act`, bitwise as numpy does it.

    ``vel = (x - before) / 2 * horizon`` (zero unless ``steady``: fewer than three frames seen;
    ``horizon`` as numpy takes an integer into float arithmetic),
    ``velocity = x + vel``; ``pred`` is ``x + vel`` (``mode`` 0: no primitive), or
    ``x + 0.5 * (step + vel)`` with the primitive's step ``path[to] - path[at]`` (``mode`` 1) or,
    past its end, ``(path[to] - path[at]) + (successor[then] - successor[start])`` (``mode`` 2).
    ``pred`` and ``velocity`` (D,) are written.
    """
    for i in range(x.shape[0]):
        vel = (x[i] - before[i]) / 2 * horizon if steady else 0.0
        velocity[i] = x[i] + vel
        if mode == 0:
            pred[i] = x[i] + vel
            continue
        step = path[to, i] - path[at, i]
        if mode == 2:
            step = step + (successor[then, i] - successor[start, i])
        pred[i] = x[i] + 0.5 * (step + vel)


def warm_up() -> None:
    """Compile (or load from the cache) every kernel here on a tiny input.

    Also looks up the BLAS library that the cycle cuts run on one thread
    (:func:`~hhmm_gym.segmentation.cycles.blas_libraries`), a one-off cost of the same kind.
    """
    from .cycles import blas_libraries

    blas_libraries()
    B, D = 6, 3
    window_push(
        np.zeros(D), np.zeros((B, D)), np.zeros((B, B)), np.zeros(B), np.zeros(B), 0, 2, 4, 1.0, np.empty(0)
    )
    x = np.zeros(D)
    numpy_sum(x)
    within(x, 1.0)
    mean_squares(x, x, x, x)
    scales = np.array([10.0, 0.05, 0.0, 30.0])
    lags = np.array([3, 3, 2, 5], dtype=np.int64)
    frame_signal(x, x, x, np.zeros((4, D)), scales, lags, 9, np.empty(D), np.empty(2 * D))
    links = np.zeros(8, dtype=np.int64)
    cost, tau = np.zeros(1), np.zeros(1, dtype=np.int64)
    viterbi_step(cost, tau, 0, np.zeros(2), 1.0, 1, links, 0, 0, np.empty(2), np.empty(2, dtype=np.int64))
    viterbi_earliest(cost, tau, 1.0, links, 0, 0, 1)
    ring = (np.zeros(D), np.zeros((B, D)), np.zeros((B, B)), np.zeros(B), np.zeros(B))
    out = np.empty(2), np.empty(2, dtype=np.int64)
    window_viterbi_step((*ring, 2, 2, 4, 1.0, np.empty(2)), cost, tau, 0, 1.0, links, 0, 0, *out)
    paths, offsets = np.zeros((4, D)), np.array([0, 2, 4], dtype=np.int64)
    window_match(np.zeros((2, 4)), np.zeros((2, D)), 2, True, 1, paths, offsets)
    best_window_match(np.zeros((2, D)), paths, offsets)
    for path in (paths, np.zeros((4, D + 1))[:, :D]):  # a contiguous path, and a view of one
        predict_pose(x, x, True, 1.0, path, 1, 0, path, 1, 0, 2, np.empty(D), np.empty(D))
