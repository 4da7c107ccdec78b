"""LibraryConfig.model: mixture and factorial primitives, in the library, the learner and its files."""

from __future__ import annotations

import numpy as np
import pytest

from hhmm_gym.hmm import GMMHMM, FactorialHMM, GaussianHMM
from hhmm_gym.learner import IncrementalHHMMLearner, LearnerConfig
from hhmm_gym.motion import pose_features
from hhmm_gym.motion.synthetic import generate
from hhmm_gym.primitives import LibraryConfig, PrimitiveLibrary
from hhmm_gym.segmentation import segment_offline

KIND = {"hmm": GaussianHMM, "gmm-hmm": GMMHMM, "fhmm": FactorialHMM}


def labelled(seed: int, cycles: int):
    seq = (["TL", "TR"] * 4 + ["idle"] + ["BL", "BR"] * 4 + ["idle"]) * cycles
    m = generate(seq, np.random.default_rng(seed))
    segs, _ = segment_offline(pose_features(m).values, 30.0)
    out = []
    for s in segs:
        if not s.idle:
            out.append((m.label_names[int(np.bincount(m.labels[s.start : s.end]).argmax())], s))
    return out


@pytest.mark.parametrize("model", ["gmm-hmm", "fhmm"])
def test_mixture_and_factorial_primitives_form_pure_and_recognise_new_repetitions(model):
    lib = PrimitiveLibrary(rate=30.0, config=LibraryConfig(model=model))
    for lab, s in labelled(7, 3):
        lib.observe(s, label=lab)
    names = sorted(lib.nodes_[p].majority_label() for p in lib.primitives)
    assert names == ["BL", "BR", "TL", "TR"]  # the twist and its return apart, as with one Gaussian
    for p in lib.primitives:
        node = lib.nodes_[p]
        assert isinstance(node.model, KIND[model])
        assert node.labels.most_common(1)[0][1] >= 0.95 * sum(node.labels.values())
    new = labelled(8, 1)  # repetitions it never saw
    hits = [lib.recognise(s.frames).primitive for _, s in new]
    ok = [
        h is not None and lib.nodes_[h].majority_label() == lab for h, (lab, _) in zip(hits, new, strict=True)
    ]
    assert np.mean(ok) >= 0.9
    traj = lib.trajectory(lib.primitives[0], 40)
    assert traj.shape == (40, lib.n_features) and np.isfinite(traj).all()


@pytest.mark.parametrize("model", ["gmm-hmm", "fhmm"])
def test_a_learner_with_other_primitives_saves_and_loads_exactly(model, tmp_path):
    from hhmm_gym.motion import paper_protocol

    m = paper_protocol(0).slice(0, 1500)
    lr = IncrementalHHMMLearner(LearnerConfig(rate=m.rate, library=LibraryConfig(model=model)))
    for f in pose_features(m).values:
        lr.observe(f)
    lr.flush()
    assert lr.library.n_primitives >= 2
    back = IncrementalHHMMLearner.load(lr.save(tmp_path / "l.npz"))
    assert back.library.config.model == model
    seg = lr.history[5] if lr.history else pose_features(m).values[:60]
    np.testing.assert_array_equal(back.library.score(seg), lr.library.score(seg))
    for p in lr.library.primitives:
        assert type(back.library.model(p)) is KIND[model]
        np.testing.assert_array_equal(back.library.model(p).transmat_, lr.library.model(p).transmat_)


def test_one_mixture_component_or_one_chain_generates_what_the_gaussian_hmm_generates():
    rng = np.random.default_rng(3)
    g = GaussianHMM(4, min_covar=1e-3)
    x = [np.cumsum(rng.normal(0, 0.1, (40, 3)), axis=0) for _ in range(3)]
    g.fit(x)
    mix = GMMHMM(4, 1, topology="left-right")
    mix.startprob_, mix.transmat_ = g.startprob_, g.transmat_
    mix.weights_, mix.means_, mix.covars_ = np.ones((4, 1)), g.means_[:, None], g.covars_[:, None]
    fh = FactorialHMM(1, 4, topology="left-right")
    fh.startprob_, fh.transmat_ = g.startprob_[None], g.transmat_[None]
    fh.weights_, fh.covars_ = g.means_.T[None], g.covars_[0]
    for n in (None, 25):
        np.testing.assert_allclose(mix.generate_mean_trajectory(n), g.generate_mean_trajectory(n))
        np.testing.assert_allclose(fh.generate_mean_trajectory(n), g.generate_mean_trajectory(n))
    X = np.concatenate(x)
    off = np.array([0, 40, 80, 120])
    np.testing.assert_allclose(mix.log_likelihood_stacked(X, off), g.log_likelihood(x), rtol=1e-10)
    one = GaussianHMM(4, min_covar=1e-3)  # one shared variance, as the factorial model has
    one.startprob_, one.transmat_, one.means_ = g.startprob_, g.transmat_, g.means_
    one.covars_ = np.tile(g.covars_[0], (4, 1))
    np.testing.assert_allclose(fh.log_likelihood_stacked(X, off), one.log_likelihood(x), rtol=1e-10)


def test_left_right_factorial_chains_keep_their_topology_through_em():
    rng = np.random.default_rng(4)
    x = [np.cumsum(rng.normal(0, 0.1, (50, 2)), axis=0) for _ in range(4)]
    m = FactorialHMM(2, 3, topology="left-right", n_iter=5).fit(x)
    for c in range(2):
        np.testing.assert_array_equal(m.startprob_[c], [1, 0, 0])
        assert np.all(np.tril(m.transmat_[c], -1) == 0) and np.all(np.triu(m.transmat_[c], 2) == 0)


def test_a_wrong_model_name_or_too_many_joint_states_is_refused():
    with pytest.raises(ValueError, match="one of 'fhmm', 'gmm-hmm', 'hmm'"):
        LibraryConfig(model="hmmm")
    with pytest.raises(ValueError, match="joint states"):
        LibraryConfig(model="fhmm", n_chains=5, primitive_states=8)
    with pytest.raises(ValueError, match="n_mix"):
        LibraryConfig(model="gmm-hmm", n_mix=0)


def test_a_malformed_mixture_or_factorial_model_in_a_file_is_a_format_error():
    from hhmm_gym.persistence import FormatError, check_loaded

    f = FactorialHMM(2, 3)
    f.weights_ = np.zeros(5)
    with pytest.raises(FormatError, match="weights_ must have shape"):
        check_loaded("hhmm_gym.hmm.factorial:FactorialHMM", f)
    g = GMMHMM(2, 2)
    g.covariance_type = "spherical"
    with pytest.raises(FormatError, match="covariance_type"):
        check_loaded("hhmm_gym.hmm.mixture:GMMHMM", g)
    g = GMMHMM(2, 2)
    g.means_ = np.zeros((2, 3))
    with pytest.raises(FormatError, match="means_ must have shape"):
        check_loaded("hhmm_gym.hmm.mixture:GMMHMM", g)


def test_recognise_returns_what_observe_gives_and_monitor_needs_no_private_method():
    """One return type for recognition: recognise() gives a Recognition (that still unpacks as
    the tuple it used to be), equal to what observe() reported for the same segment; the monitor's
    two needs are public methods."""
    import inspect

    from conftest import watched

    import hhmm_gym.monitor
    from hhmm_gym.primitives import Recognition

    lr = watched(0, n_frames=1500)
    lib = lr.library
    seg = list(lr.history)[-1]
    rec = lib.recognise(seg)
    assert isinstance(rec, Recognition) and rec.n_frames == len(seg)
    primitive, loglik, accepted = rec
    assert primitive == rec.primitive and loglik is rec.loglik and accepted is rec.accepted
    again = lib.recognise_observation(lib.observation(seg))
    assert again.primitive == rec.primitive
    np.testing.assert_array_equal(again.loglik, rec.loglik)
    np.testing.assert_array_equal(again.accepted, rec.accepted)
    assert rec.known == (rec.primitive is not None)
    pid = lib.primitives[0]
    frames = [e.frames for e in lib.nodes_[pid].exemplars]
    np.testing.assert_array_equal(lib.held_out_scores(frames), lib._held_out(frames))
    source = inspect.getsource(hhmm_gym.monitor)
    assert "lib._held_out" not in source and "lib._recognise" not in source
