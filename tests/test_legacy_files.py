"""Files saved before the shared HMM base (learner format 2) load, and go on as they did then."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from envs.sources import load_source
from hhmm_gym.hmm import GMMHMM, PRIMITIVE_MODELS, FactorialHMM, GaussianHMM
from hhmm_gym.learner import FORMAT_VERSION, IncrementalHHMMLearner
from hhmm_gym.motion import pose_features
from hhmm_gym.persistence import FormatError, load_state, save_state
from hhmm_gym.primitives import LibraryConfig

LEGACY = Path(__file__).parent / "data" / "legacy"
KIND = "hhmm-gym-test-model"


def _sequences() -> list[np.ndarray]:
    with np.load(LEGACY / "sequences.npz") as z:
        return [z[f"arr_{i}"] for i in range(len(z.files))]


@pytest.mark.parametrize(
    ("name", "cls", "topology"),
    [
        ("gaussian", GaussianHMM, "left-right"),
        ("gaussian_ergodic_full", GaussianHMM, "ergodic"),
        ("gmm", GMMHMM, "left-right"),
        ("gmm_unfitted", GMMHMM, "ergodic"),
        ("fhmm", FactorialHMM, "left-right"),
        ("fhmm_ergodic", FactorialHMM, "ergodic"),
    ],
)
def test_an_old_model_file_loads_in_todays_vocabulary_and_scores_as_it_did(name, cls, topology) -> None:
    model = load_state(LEGACY / f"{name}.npz", KIND, 1)
    assert type(model) is cls
    assert model.topology == topology and model.left_right == (topology == "left-right")
    assert not hasattr(model, "seed") and "left_right" not in vars(model)
    want = json.loads((LEGACY / "log_likelihoods.json").read_text())[name]
    seqs = _sequences()
    if want is None:
        assert not model.is_fitted
        model.fit(seqs)  # an unfitted model goes on to fit
        assert np.isfinite(model.log_likelihood(seqs)).all()
        return
    np.testing.assert_array_equal(model.log_likelihood(seqs), want)


def test_an_old_model_saved_again_holds_only_todays_attributes(tmp_path: Path) -> None:
    model = load_state(LEGACY / "gmm.npz", KIND, 1)
    save_state(model, tmp_path / "m.npz", KIND, 1)
    meta = json.loads(np.load(tmp_path / "m.npz")["__meta__"].tobytes())
    attrs = meta["state"]["attrs"]
    assert "random_state" in attrs and "topology" in attrs
    assert "seed" not in attrs and "left_right" not in attrs
    again = load_state(tmp_path / "m.npz", KIND, 1)
    np.testing.assert_array_equal(again.log_likelihood(_sequences()), model.log_likelihood(_sequences()))


def test_a_version_2_learner_file_loads_and_goes_on_as_the_code_that_wrote_it_did() -> None:
    learner = IncrementalHHMMLearner.load(LEGACY / "learner_gmm-hmm_v2.npz")
    first = json.loads((LEGACY / "learner_gmm-hmm_v2.json").read_text())
    assert learner.library.n_primitives == first["n_primitives"]
    scores = [learner.library.score(f).tolist() for f in list(learner.history)[:5]]
    np.testing.assert_array_equal(scores, first["scores"])
    assert all(type(learner.library.model(p)) is GMMHMM for p in range(learner.library.n_primitives))

    motion = load_source("synthetic", "paper", seed=0)
    F = pose_features(motion).values
    for t in range(600, 1500):
        learner.observe(F[t], motion.label_name(t))
        learner.act(F[t])
    learner.flush()
    then = json.loads((LEGACY / "learner_gmm-hmm_v2_goes_on.json").read_text())
    assert learner.library.n_primitives == then["n_primitives"]
    assert len(learner.segments) == then["n_segments"]
    # to rounding: the same arithmetic on another CPU (its BLAS kernels) differs in the last bits
    np.testing.assert_allclose(
        [learner.library.score(f).tolist() for f in list(learner.history)[-4:]], then["scores"], rtol=1e-12
    )
    np.testing.assert_allclose(np.asarray(learner.upper.transmat_), then["upper_transmat"], rtol=1e-9)


def test_todays_learner_files_are_version_4_and_a_newer_version_is_refused(tmp_path: Path) -> None:
    learner = IncrementalHHMMLearner.load(LEGACY / "learner_gmm-hmm_v2.npz")
    path = learner.save(tmp_path / "learner.npz")
    assert FORMAT_VERSION == 4
    assert json.loads(np.load(path)["__meta__"].tobytes())["version"] == 4
    assert IncrementalHHMMLearner.load(path).library.n_primitives == learner.library.n_primitives
    obj = load_state(path, "hhmm-gym-learner", 4)
    save_state(obj, tmp_path / "v5.npz", "hhmm-gym-learner", 5)
    with pytest.raises(FormatError, match=r"format version 5.*reads versions \[2, 3, 4\]"):
        IncrementalHHMMLearner.load(tmp_path / "v5.npz")


def test_the_primitive_model_is_chosen_through_the_registry() -> None:
    assert PRIMITIVE_MODELS == {"hmm": GaussianHMM, "gmm-hmm": GMMHMM, "fhmm": FactorialHMM}
    cfg = LibraryConfig(model="fhmm", n_chains=3, n_iter=7)
    m = PRIMITIVE_MODELS[cfg.model].for_primitive(cfg, 4)
    assert (type(m), m.n_chains, m.n_states, m.n_iter, m.topology) == (FactorialHMM, 3, 4, 7, "left-right")
    with pytest.raises(ValueError, match="LibraryConfig.model must be one of 'fhmm', 'gmm-hmm', 'hmm'"):
        LibraryConfig(model="hsmm")
