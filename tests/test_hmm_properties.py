"""Property tests: any finite data gives a finite, normalised model."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from hhmm_gym.hmm import GaussianHMM


@st.composite
def data_and_model(draw):
    n_features = draw(st.integers(1, 4))
    n_states = draw(st.integers(1, 4))
    n_seq = draw(st.integers(1, 3))
    elems = st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False, width=64)
    seqs = []
    for _ in range(n_seq):
        T = draw(st.integers(n_states, 30))
        x = draw(arrays(np.float64, (T, n_features), elements=elems))
        const_cols = draw(st.lists(st.integers(0, n_features - 1), max_size=n_features))
        for c in const_cols:
            x[:, c] = x[0, c]
        seqs.append(x)
    topology = draw(st.sampled_from(["left-right", "ergodic"]))
    cov = draw(st.sampled_from(["diag", "full"]))
    return seqs, GaussianHMM(n_states, topology=topology, covariance_type=cov, n_iter=5, random_state=0)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data_and_model())
def test_fit_on_arbitrary_finite_data_stays_normalised(case) -> None:
    seqs, m = case
    m.fit(seqs)
    for name in ("startprob_", "transmat_", "means_", "covars_"):
        assert np.all(np.isfinite(getattr(m, name))), name
    np.testing.assert_allclose(m.startprob_.sum(), 1.0, rtol=1e-9)
    np.testing.assert_allclose(m.transmat_.sum(1), 1.0, rtol=1e-9)
    assert np.all(m.transmat_ >= 0) and np.all(m.startprob_ >= 0)
    assert np.all(np.isfinite(m.log_likelihood(seqs)))
