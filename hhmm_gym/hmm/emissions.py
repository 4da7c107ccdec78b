"""Gaussian emission log-densities and covariance floors.

All functions compute the log-density of every frame under every state in
one array operation, so the recursions never loop over frames to evaluate
emissions.
"""

from __future__ import annotations

import numpy as np

LOG_2PI = float(np.log(2.0 * np.pi))


def diag_log_density(X: np.ndarray, means: np.ndarray, covars: np.ndarray) -> np.ndarray:
    """Log-density of frames under diagonal-covariance Gaussians.

    Parameters
    ----------
    X : ndarray, shape (T, K)
        Frames.
    means : ndarray, shape (N, K)
        One mean per state.
    covars : ndarray, shape (N, K)
        Diagonal variances per state, all strictly positive.

    Returns
    -------
    ndarray, shape (T, N)
        ``log N(X[t]; means[i], diag(covars[i]))``.
    """
    prec = 1.0 / covars  # (N, K)
    # Expand |x - mu|^2_P = x^2 . P - 2 x . (mu P) + mu^2 . P as matrix products.
    quad = (X * X) @ prec.T - 2.0 * (X @ (means * prec).T) + np.sum(means * means * prec, axis=1)
    # Cancellation can make quad slightly negative for x == mu; it is a squared norm.
    np.maximum(quad, 0.0, out=quad)
    log_det = np.sum(np.log(covars), axis=1)  # (N,)
    return -0.5 * (X.shape[1] * LOG_2PI + log_det + quad)


def full_log_density(X: np.ndarray, means: np.ndarray, covars: np.ndarray) -> np.ndarray:
    """:func:`diag_log_density` with full covariances: ``covars`` of shape (N, K, K), each
    symmetric positive-definite; the result is again (T, N)."""
    n_states, n_features = means.shape
    out = np.empty((X.shape[0], n_states))
    chol = np.linalg.cholesky(covars)  # (N, K, K), lower
    for i in range(n_states):
        # Solve L z = (x - mu)^T for all frames at once.
        diff = (X - means[i]).T  # (K, T)
        z = _solve_lower(chol[i], diff)
        log_det = 2.0 * np.sum(np.log(np.diag(chol[i])))
        out[:, i] = -0.5 * (n_features * LOG_2PI + log_det + np.sum(z * z, axis=0))
    return out


def _solve_lower(L: np.ndarray, B: np.ndarray) -> np.ndarray:
    from scipy.linalg import solve_triangular

    return solve_triangular(L, B, lower=True, check_finite=False)


def floor_diag(covars: np.ndarray, min_covar: float) -> np.ndarray:
    """Clip diagonal variances from below at ``min_covar``.

    This is the constrained maximum-likelihood variance when the variance
    may not fall below the floor, so Baum-Welch stays monotone.

    Parameters
    ----------
    covars : ndarray, shape (..., K)
    min_covar : float

    Returns
    -------
    ndarray, same shape
    """
    return np.maximum(covars, min_covar)


def floor_full(covars: np.ndarray, min_covar: float) -> np.ndarray:
    """Clip the eigenvalues of full covariances from below at ``min_covar``.

    Eigenvalue clipping is the maximum-likelihood covariance under the
    constraint ``Sigma >= min_covar * I``, so Baum-Welch stays monotone, and
    a still joint (zero variance) never makes a singular matrix.

    Parameters
    ----------
    covars : ndarray, shape (N, K, K)
    min_covar : float

    Returns
    -------
    ndarray, shape (N, K, K)
    """
    sym = 0.5 * (covars + np.swapaxes(covars, -1, -2))
    vals, vecs = np.linalg.eigh(sym)
    vals = np.maximum(vals, min_covar)
    out = (vecs * vals[..., None, :]) @ np.swapaxes(vecs, -1, -2)
    return 0.5 * (out + np.swapaxes(out, -1, -2))
