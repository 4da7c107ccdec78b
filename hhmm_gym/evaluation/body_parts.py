"""Where, in the body, a segment departs from a primitive: per-part log-likelihoods.

A diagonal-covariance HMM's log-likelihood of a segment does not split
exactly over features (the state path couples them), but its expected
complete-data log-likelihood under the state posteriors does:

    sum_t sum_i gamma_t(i) sum_k log N(x_tk | mu_ik, var_ik)

and summing the inner sum over the columns of one body part gives that
part's share. ``scripts/eval_cross_subject.py`` uses it to say which parts of
a new person's movement a primitive learned on another person rejects.
"""

from __future__ import annotations

import functools
from types import MappingProxyType

import numpy as np

from ..hmm import GaussianHMM
from ..motion.features import feature_names

# Body parts by the leading part of the humanoid's angle names (root_* is the pelvis).
PARTS: dict[str, tuple[str, ...]] = {
    "left_leg": ("lfemur", "ltibia", "lfoot", "ltoes"),
    "right_leg": ("rfemur", "rtibia", "rfoot", "rtoes"),
    "trunk": ("lowerback", "upperback", "thorax"),
    "neck_head": ("lowerneck", "upperneck", "head"),
    "left_arm": ("lclavicle", "lhumerus", "lradius", "lwrist", "lhand", "lfingers", "lthumb"),
    "right_arm": ("rclavicle", "rhumerus", "rradius", "rwrist", "rhand", "rfingers", "rthumb"),
    "pelvis": ("root_",),
}


@functools.lru_cache(maxsize=4)
def part_columns(n_columns: int) -> MappingProxyType:
    """Column indices of each body part in a primitive's observation.

    Parameters
    ----------
    n_columns : int
        Width of the observation: the pose features (59), or the pose features
        followed by their directions of movement (118, the library's default).

    Returns
    -------
    mapping of str to ndarray of int
        Every column belongs to exactly one part (read-only, shared between calls).
    """
    names = feature_names()
    if n_columns not in (len(names), 2 * len(names)):
        raise ValueError(
            f"expected {len(names)} pose columns or {2 * len(names)} (poses and directions), got {n_columns}"
        )
    part = []
    for n in names:
        hits = [p for p, keys in PARTS.items() if n.startswith(keys)]
        if len(hits) != 1:
            raise ValueError(f"feature {n!r} belongs to {len(hits)} body parts, not one")
        part.append(hits[0])
    part = np.array(part * (n_columns // len(names)))
    cols = {p: np.flatnonzero(part == p) for p in PARTS}
    for c in cols.values():
        c.flags.writeable = False
    return MappingProxyType(cols)


def part_log_likelihood(model: GaussianHMM, z: np.ndarray) -> dict[str, float]:
    """Per-frame expected log-likelihood of a segment under a primitive, split by body part.

    Parameters
    ----------
    model : GaussianHMM
        A diagonal-covariance primitive.
    z : ndarray, shape (T, C)
        The segment as the library observes it (``PrimitiveLibrary.observation``).

    Returns
    -------
    dict of str to float
        Part name to its share, in nats per frame; the shares add up to the
        expected complete-data emission log-likelihood per frame.
    """
    if not isinstance(model, GaussianHMM) or model.covariance_type != "diag":
        raise ValueError("part_log_likelihood needs a diagonal-covariance GaussianHMM primitive")
    z = np.asarray(z, dtype=np.float64)
    if z.ndim != 2 or z.shape[1] != model.n_features_:
        raise ValueError(f"z must have shape (T, {model.n_features_}), got {z.shape}")
    gamma = model.posteriors(z)  # (T, N)
    mu, var = np.asarray(model.means_), np.asarray(model.covars_)  # (N, C) each
    # E[log N] per column: sum_t sum_i gamma_ti * log N(z_tk | mu_ik, var_ik), per frame
    sq = gamma.T @ (z * z) - 2 * mu * (gamma.T @ z) + gamma.sum(0)[:, None] * mu * mu  # (N, C)
    per_col = -0.5 * (gamma.sum(0) @ np.log(2 * np.pi * var) + (sq / var).sum(0)) / len(z)
    return {p: float(per_col[cols].sum()) for p, cols in part_columns(z.shape[1]).items()}
