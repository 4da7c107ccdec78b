"""Synthetic streams with known anomalies, for evaluating activity monitoring.

A demonstrator that cycles through a few exercises (each a go/return pair
of the synthetic demonstrator: arm raise, bow, squat, side arm raise) in a
fixed order, repeating each a few times. A learner watches a normal stream;
a test stream then has anomalies injected at known frames:

- ``unseen``: an exercise the learner never saw (knee raise, twist);
- ``order``: a known exercise, but skipping ahead in the order (a
  transition the chain never makes);
- ``slow``: a known exercise at half speed (its frames stretched in time);
- ``small``: a known exercise at half amplitude (about the pose it starts from);
- ``tremor``: a known exercise with a 6 Hz tremor of 0.03 rad on every hinge.

The edits are made on the pose features (:func:`~hhmm_gym.motion.pose_features`),
which is what the learner and the monitor see.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .features import pose_features
from .synthetic import IDLE, LABEL_NAMES, PRIMITIVES, generate, markov_sequence

KNOWN = [("AR", "AL"), ("BL", "BR"), ("SL", "SR"), ("SAR", "SAL")]
UNSEEN = [("KR", "KL"), ("TL", "TR")]
KINDS = ("unseen", "order", "slow", "small", "tremor")
SENSOR_NOISE = 0.005  # rad, as :func:`~hhmm_gym.motion.synthetic.generate` adds


def cycle_chain(repeat: float = 0.4, idle: float = 0.1) -> tuple[np.ndarray, list[str]]:
    """A chain over :data:`KNOWN` in a fixed order: after an exercise, the same again, the next, or idle.

    Returns
    -------
    transmat : ndarray, shape (13, 13)
    names : list of str
        :data:`~hhmm_gym.motion.synthetic.LABEL_NAMES`.
    """
    names = list(LABEL_NAMES)
    P = np.zeros((len(names), len(names)))
    ix = names.index
    for k, (go, back) in enumerate(KNOWN):
        nxt = KNOWN[(k + 1) % len(KNOWN)][0]
        P[ix(go), ix(back)] = 1.0
        P[ix(back), ix(go)] = repeat
        P[ix(back), ix(nxt)] = 1.0 - repeat - idle
        P[ix(back), ix(IDLE)] = idle
    for go, _ in KNOWN:
        P[ix(IDLE), ix(go)] = 1.0 / len(KNOWN)
    for go, back in UNSEEN:  # never reached, but rows must be stochastic
        P[ix(go), ix(back)] = 1.0
        P[ix(back), ix(IDLE)] = 1.0
    return P, names


def _cycle_sequence(n_primitives: int, rng: np.random.Generator) -> list[str]:
    """A rest, then ``n_primitives`` drawn from :func:`cycle_chain`, the last exercise finished."""
    P, names = cycle_chain()
    seq = [IDLE, *markov_sequence(P, names, n_primitives, rng, start=IDLE)]
    if seq[-1] != IDLE and PRIMITIVES[seq[-1]].end != "neutral":
        seq.append(next(b for g, b in KNOWN if g == seq[-1]))
    return seq


def normal_features(n_primitives: int, rng: np.random.Generator, rate: float = 30.0) -> np.ndarray:
    """Pose features, shape (T, 59), of a normal stream of ``n_primitives`` from :func:`cycle_chain`."""
    return pose_features(generate(_cycle_sequence(n_primitives, rng), rng, rate=rate)).values


@dataclass
class Anomaly:
    """One injected anomaly: its kind and its frames ``start .. end`` in the test stream."""

    kind: str
    start: int
    end: int


def _pairs(seq: list[str]) -> list[int]:
    """Indices of the go primitives whose pair ends in neutral (the place for an exercise)."""
    return [i for i, s in enumerate(seq) if s in dict(KNOWN) and i + 1 < len(seq)]


def anomalous_stream(
    n_primitives: int,
    rng: np.random.Generator,
    per_kind: int = 3,
    kinds: tuple[str, ...] = KINDS,
    rate: float = 30.0,
) -> tuple[np.ndarray, list[Anomaly], list[Anomaly]]:
    """A stream from :func:`cycle_chain` with ``per_kind`` anomalies of each kind injected.

    Parameters
    ----------
    n_primitives : int
        Primitives of the normal stream the anomalies go into.
    rng : numpy.random.Generator
    per_kind : int
    kinds : tuple of str
        From :data:`KINDS`.

    Returns
    -------
    features : ndarray, shape (T, 59)
    anomalies : list of Anomaly
        In frame order. Besides the planned ones, every exercise the chain
        cannot reach from the one before it is an ``order`` anomaly (a jump
        ahead breaks the transition out of it too).
    ignored : list of Anomaly
        Kind ``"ignore"``: the exercise right after an unseen one (neither
        normal nor planned: its transition comes from a movement the learner
        does not know).
    """
    bad = [k for k in kinds if k not in KINDS]
    if bad:
        raise ValueError(f"unknown anomaly kinds {bad}; known: {', '.join(KINDS)}")
    P, names = cycle_chain()
    seq = _cycle_sequence(n_primitives, rng)
    # exercises (go index) chosen for the anomalies, apart from one another and from the start
    gos = [i for i in _pairs(seq) if i > 6]
    want = per_kind * len(kinds)
    if len(gos) < 2 * want:
        raise ValueError(f"{n_primitives} primitives leave room for {len(gos) // 2} anomalies, not {want}")
    picks = sorted(rng.choice(np.arange(0, len(gos), 2), size=want, replace=False))
    plan = list(rng.permutation([k for k in kinds for _ in range(per_kind)]))
    edits: dict[int, str] = {}
    for p, kind in zip(picks, plan, strict=True):
        i = gos[p]
        if kind == "unseen":
            go, back = UNSEEN[int(rng.integers(len(UNSEEN)))]
            seq[i], seq[i + 1] = go, back
        elif kind == "order":
            # what came before i ended an exercise (or idle): jump two places on in the cycle
            prev = next((s for s in reversed(seq[:i]) if s in dict(KNOWN).values()), None)
            k = [b for _, b in KNOWN].index(prev) if prev is not None else 0
            go, back = KNOWN[(k + 2) % len(KNOWN)]
            seq[i], seq[i + 1] = go, back
        edits[i] = kind
    # a jump in the order also breaks the transition out of it: every go the chain cannot reach
    # from the exercise before it is an order anomaly; after an unseen exercise, none is normal
    backs = {b: g for g, b in KNOWN}
    ignore: set[int] = set()
    for j in _pairs(seq):
        prev = next((s for s in reversed(seq[:j]) if s == IDLE or PRIMITIVES[s].end == "neutral"), IDLE)
        if j in edits:
            continue
        if prev in dict(UNSEEN).values():
            ignore.add(j)
        elif prev in backs and P[names.index(prev), names.index(seq[j])] == 0:
            edits[j] = "order"
    m = generate(seq, rng, rate=rate)
    F = pose_features(m).values
    bounds = list(m.boundaries) + [len(F)]
    pieces, anomalies, ignored, t = [], [], [], 0
    i = 0
    while i < len(seq):
        a = bounds[i]
        kind = edits.get(i)
        if i in ignore:
            b = bounds[i + 2]
            ignored.append(Anomaly("ignore", int(t), int(t + b - a)))
            pieces.append(F[a:b])
            t += b - a
            i += 2
            continue
        if kind is None:
            b = bounds[i + 1]
            pieces.append(F[a:b])
            t += b - a
            i += 1
            continue
        b = bounds[i + 2]  # the go and its return
        x = F[a:b].copy()
        if kind == "order":
            b = bounds[i + 1]  # the transition into the go is what is wrong
            x = F[a:b].copy()
            i += 1
        else:
            i += 2
        if kind == "slow":
            u = np.linspace(0, len(x) - 1, 2 * len(x))
            x = np.stack([np.interp(u, np.arange(len(x)), x[:, j]) for j in range(x.shape[1])], axis=1)
            # interpolation averages the sensor noise away; a slow movement is measured as noisily
            x[:, :56] += rng.normal(0.0, SENSOR_NOISE / np.sqrt(2), (len(x), 56))
        elif kind == "small":
            x = x[0] + 0.5 * (x - x[0])
        elif kind == "tremor":
            tt = np.arange(len(x)) / rate
            phase = rng.uniform(0, 2 * np.pi, 56)
            x[:, :56] += 0.03 * np.sin(2 * np.pi * 6.0 * tt[:, None] + phase[None, :])
        anomalies.append(Anomaly(str(kind), int(t), int(t + len(x))))
        pieces.append(x)
        t += len(x)
    return np.concatenate(pieces), anomalies, ignored
