"""Bad input to the HMM core: a ValueError naming the sequence and the problem."""

from __future__ import annotations

import numpy as np
import pytest

from hhmm_gym.hmm import GaussianHMM, forward
from tests.conftest import random_model


def test_nan_names_sequence_frame_and_feature(rng: np.random.Generator) -> None:
    good = rng.normal(size=(20, 3))
    bad = good.copy()
    bad[7, 2] = np.nan
    with pytest.raises(
        ValueError, match=r"sequences\[1\] contains NaN or inf \(first at frame 7, feature 2; "
    ):
        GaussianHMM(3).fit([good, bad])


def test_inf_is_refused(rng: np.random.Generator) -> None:
    x = rng.normal(size=(20, 3))
    x[0, 0] = np.inf
    with pytest.raises(ValueError, match="NaN or inf"):
        GaussianHMM(3).fit(x)


def test_wrong_number_of_columns(rng: np.random.Generator) -> None:
    with pytest.raises(ValueError, match=r"sequences\[2\] has 4 features, expected 3"):
        GaussianHMM(2).fit([rng.normal(size=(10, 3)), rng.normal(size=(10, 3)), rng.normal(size=(10, 4))])
    m = random_model(3, 3, "ergodic", "diag", rng)
    with pytest.raises(ValueError, match=r"X\[0\] has 5 features, expected 3"):
        m.score_samples(rng.normal(size=(10, 5)))


def test_empty_inputs() -> None:
    with pytest.raises(ValueError, match="sequences is empty"):
        GaussianHMM(2).fit([])
    with pytest.raises(ValueError, match=r"sequences\[0\] has no frames"):
        GaussianHMM(2).fit([np.zeros((0, 3))])
    with pytest.raises(ValueError, match="must be 2-D"):
        GaussianHMM(2).fit([np.zeros(5)])
    with pytest.raises(ValueError, match="not a numeric array"):
        GaussianHMM(2).fit([[["a", "b"]]])


def test_sequence_too_short_for_left_right(rng: np.random.Generator) -> None:
    with pytest.raises(ValueError, match=r"sequence 1 has 3 frames, fewer than the 5"):
        GaussianHMM(5).fit([rng.normal(size=(10, 2)), rng.normal(size=(3, 2))])
    # Skipping states shortens the shortest path through the model.
    GaussianHMM(5, max_jump=2).fit([rng.normal(size=(10, 2)), rng.normal(size=(3, 2))])


def test_unfitted_model_says_so(rng: np.random.Generator) -> None:
    with pytest.raises(AttributeError, match="call fit"):
        GaussianHMM(3).score(rng.normal(size=(10, 2)))


def test_bad_settings(rng: np.random.Generator) -> None:
    # the constructor only stores (hmmlearn's convention); fit says what is wrong, naming the setting
    X = rng.normal(size=(20, 2))
    for kwargs, name in [
        ({"topology": "circular"}, "topology"),
        ({"min_covar": 0}, "min_covar"),
        ({"n_states": 0}, "n_states"),
        ({"max_jump": 0}, "max_jump"),
        ({"covariance_type": "tied"}, "covariance_type"),
        ({"params": "stx"}, "params"),
        ({"n_iter": 2.5}, "n_iter"),
    ]:
        settings = {"n_states": 3, **kwargs}
        model = GaussianHMM(**settings)
        assert model.n_states == settings["n_states"]  # stored as given
        with pytest.raises(ValueError, match=name):
            model.fit(X)


def test_settings_are_checked_before_hand_set_arrays_are_used() -> None:
    m = GaussianHMM(2, topology="circular")
    m.startprob_, m.transmat_ = np.array([0.5, 0.5]), np.full((2, 2), 0.5)
    m.means_, m.covars_ = np.zeros((2, 1)), np.ones((2, 1))
    with pytest.raises(ValueError, match="topology"):
        m.score(np.zeros((3, 1)))


def test_forward_checks_shapes() -> None:
    with pytest.raises(ValueError, match=r"do not match 3 states"):
        forward(np.zeros((4, 3)), np.ones(2) / 2, np.eye(2))
    with pytest.raises(ValueError, match="NaN"):
        forward(np.full((4, 2), np.nan), np.ones(2) / 2, np.eye(2))
    with pytest.raises(ValueError, match=r"\(T, N\) array"):
        forward(np.zeros(4), np.ones(2) / 2, np.eye(2))
