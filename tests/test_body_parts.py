"""Per-body-part log-likelihoods (hhmm_gym.evaluation.body_parts) and scripts/eval_cross_subject.py."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import norm

from hhmm_gym.evaluation.body_parts import PARTS, part_columns, part_log_likelihood
from hhmm_gym.hmm import GaussianHMM
from hhmm_gym.motion.features import feature_names

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "cmu"
K = len(feature_names())


def test_every_column_in_one_part():
    for width in (K, 2 * K):
        cols = part_columns(width)
        assert set(cols) == set(PARTS)
        allc = np.concatenate(list(cols.values()))
        assert sorted(allc.tolist()) == list(range(width))
    names = feature_names()
    assert {names[i] for i in part_columns(K)["right_arm"]} >= {"rradiusrx", "rhumerusrx", "rhandrz"}
    with pytest.raises(ValueError, match="pose columns"):
        part_columns(K + 1)


def _model_and_data(rng):
    t = np.linspace(0, 1, 40)
    base = np.sin(2 * np.pi * np.outer(t, rng.uniform(0.5, 1.5, 2 * K)))
    seqs = [base + 0.05 * rng.standard_normal(base.shape) for _ in range(4)]
    return GaussianHMM(4, n_iter=5).fit(seqs), seqs


def test_shares_are_the_expected_emission_loglik():
    rng = np.random.default_rng(0)
    m, seqs = _model_and_data(rng)
    z = seqs[0]
    shares = part_log_likelihood(m, z)
    gamma = m.posteriors(z)
    brute = sum(
        gamma[t, i] * norm.logpdf(z[t], m.means_[i], np.sqrt(m.covars_[i])).sum()
        for t in range(len(z))
        for i in range(m.n_states)
    ) / len(z)
    assert sum(shares.values()) == pytest.approx(brute, rel=1e-9)


def test_an_offset_in_one_part_shows_in_that_part():
    rng = np.random.default_rng(1)
    m, seqs = _model_and_data(rng)
    z = seqs[1].copy()
    before = part_log_likelihood(m, z)
    z[:, part_columns(2 * K)["left_arm"]] += 0.3  # left arm only, 24 columns
    after = part_log_likelihood(m, z)
    drop = {p: before[p] - after[p] for p in PARTS}
    assert drop["left_arm"] > 10
    assert max(abs(drop[p]) for p in PARTS if p != "left_arm") < 0.1 * drop["left_arm"]


def test_rejects_what_it_cannot_split():
    rng = np.random.default_rng(2)
    m, seqs = _model_and_data(rng)
    with pytest.raises(ValueError, match="shape"):
        part_log_likelihood(m, seqs[0][:, :K])
    full = GaussianHMM(2, covariance_type="full", n_iter=2).fit([s[:, :4] for s in seqs])
    with pytest.raises(ValueError, match="diagonal"):
        part_log_likelihood(full, seqs[0][:, :4])


@pytest.mark.skipif(not (DATA / "13_29.amc").exists(), reason="needs ../shared/data/cmu")
def test_cross_subject_script_on_cmu(tmp_path):
    sys.path.insert(0, str(ROOT / "scripts"))
    import eval_cross_subject

    out, md, png = tmp_path / "cs.json", tmp_path / "cs.md", tmp_path / "cs.png"
    argv = ["--json", str(out), "--markdown", str(md), "--plot", str(png)]
    eval_cross_subject.main(argv + ["--grid", "library.tightness=1.0"])
    doc = json.loads(out.read_text())
    assert [r["settings"] for r in doc["results"]] == [{}, {"library.tightness": 1.0}]
    first = doc["results"][0]
    assert len(first["pairs"]) == 6 and sum(p["same_subject"] for p in first["pairs"]) == 2
    same, cross = first["summary"]["same_subject"], first["summary"]["cross_subject"]
    assert same["n_segments"] > 10 and cross["n_segments"] > 10
    # the figure docs/primitives.md reports: a primitive recognises its own subject's new repetitions
    # far more often than another subject's
    assert same["recognised_right"] > cross["recognised_right"] + 0.3
    assert same["margin_median"] > 0 > cross["margin_median"]
    for s in (same, cross):
        assert s["recognised_right"] + s["recognised_other"] + s["unknown"] == pytest.approx(1.0)
    ceiling = first["first_sight_ceiling"]
    assert set(ceiling) == {"13_29", "13_30", "14_14"} and all(0 < v < 1 for v in ceiling.values())
    text = md.read_text()
    assert png.stat().st_size > 10_000 and "| other subject |" in text
    assert "| library.tightness=1.0 |" in text  # the spread table


def test_first_sight_ceiling_counts_all_but_the_first_k():
    sys.path.insert(0, str(ROOT / "scripts"))
    import eval_cross_subject

    labels = np.array([0] * 40 + [1] * 20)  # 4 segments of A, 2 of B, 10 frames each
    rec = {"labels": labels, "label_names": ["A", "B"]}
    segs = [{"exercise": "AB"[i >= 4], "start": 10 * i, "end": 10 * i + 10} for i in range(6)]
    assert eval_cross_subject.first_sight_ceiling(rec, segs, 3) == pytest.approx(10 / 60)  # A's 4th only
    assert eval_cross_subject.first_sight_ceiling(rec, segs, 1) == pytest.approx(40 / 60)
    segs[5]["exercise"] = "A"  # a segment named for the wrong exercise scores nothing
    assert eval_cross_subject.first_sight_ceiling(rec, segs, 1) == pytest.approx(30 / 60)
