"""hhmm-gym sweep: settings parsed and checked, real scores, a tiny grid through a local Ray instance."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

from agents.cli import main
from agents.commands import sweep
from agents.commands.settings import SettingError
from hhmm_gym.motion.amc import default_data_dir
from hhmm_gym.runs import read_csv

DATA = default_data_dir()
needs_cmu = pytest.mark.skipif(not (DATA / "13_29.amc").exists(), reason="needs ../shared/data/cmu")


def test_settings_are_parsed_with_the_fields_types() -> None:
    assert sweep.parse_setting("library.min_exemplars=3,6", random=False) == ("library.min_exemplars", [3, 6])
    key, rng = sweep.parse_setting("segmenter.switch_cost_scale=0.2:0.4", random=True)
    assert key == "segmenter.switch_cost_scale" and rng == (0.2, 0.4)
    assert sweep.parse_setting("segmenter.snap=false", random=False)[1] == [False]
    cfg = sweep.learner_config({"library.min_exemplars": 4.0, "segmenter.sigma_scale": 0.7})
    assert cfg.library.min_exemplars == 4 and isinstance(cfg.library.min_exemplars, int)
    assert cfg.segmenter.sigma_scale == 0.7


@pytest.mark.parametrize(
    "spec,message",
    [
        ("library.min_exemplar=3", "no field 'min_exemplar'"),
        ("upper.prune=3", "must start with 'library.'"),
        ("library.min_exemplars", "must look like"),
        ("library.min_exemplars=three", "not a number"),
        ("library.tightness=", "no values"),
        ("library.tightness=0.3:0.7", "a lo:hi range is drawn from only by hhmm-gym sweep --random N"),
    ],
)
def test_bad_settings_are_refused(spec: str, message: str) -> None:
    with pytest.raises(SettingError, match=message):
        sweep.parse_setting(spec, random=False)


def test_bad_values_are_refused_before_ray_starts(capsys: pytest.CaptureFixture, tmp_path) -> None:
    code = main(["sweep", "--set", "library.min_exemplars=4,x", "--out", str(tmp_path / "s")])
    assert code == 2
    assert "not a number" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()


def test_missing_ray_says_how_to_install(monkeypatch: pytest.MonkeyPatch, tmp_path) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray now raises ImportError
    with pytest.raises(sweep.SweepError, match=r"--runner ray needs Ray Tune.*pip install .*\[sweep\]"):
        sweep.run_sweep(
            [], {"library.min_exemplars": [3]}, False, 0, "alone", "hamming", tmp_path, runner="ray"
        )


@needs_cmu
def test_scores_are_real(tmp_path) -> None:
    recs = sweep.load_recordings(DATA, max_seconds=25)
    assert [r["name"] for r in recs] == ["13_29", "13_30", "14_14"]
    s = sweep.evaluate(recs, {"library.min_exemplars": 3}, "in-turn")
    assert s["n_primitives"] >= 1
    for k in ("strict_many_to_one_accuracy", "many_to_one_accuracy", "final_strict_many_to_one_accuracy"):
        assert 0.0 < s[k] <= 1.0
    # unknown frames counted wrong can only lower the figure
    assert s["strict_many_to_one_accuracy"] <= s["many_to_one_accuracy"] + 1e-12
    assert 0.0 <= s["hamming"] < 1.0


@needs_cmu
def test_tiny_grid_on_local_ray(tmp_path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "sweep"
    argv = ["sweep", "--set", "library.min_exemplars=3,6", "--max-seconds", "20", "--num-cpus", "2"]
    assert main([*argv, "--runner", "ray", "--out", str(out)]) == 0
    assert (out / "results.csv").read_text().startswith("# format: hhmm-gym/sweep-results, version: 1\n")
    rows = read_csv(out / "results.csv")
    assert [int(r["library.min_exemplars"]) for r in rows] == [3, 6]
    doc = json.loads((out / "results.json").read_text())
    assert (
        doc["format"] == "hhmm-gym/sweep"
        and doc["version"] == 2
        and "numpy" in doc["packages"]
        and doc["recordings"] == ["13_29", "13_30", "14_14"]
    )
    assert (out / "sweep.png").stat().st_size > 1000
    # what Ray's worker computed is what the evaluation gives in this process
    recs = sweep.load_recordings(DATA, max_seconds=20)
    want = sweep.evaluate(recs, {"library.min_exemplars": 3}, "alone")
    got = doc["trials"][0]
    for k in ("n_primitives", "final_strict_many_to_one_accuracy", "hamming"):
        assert got[k] == pytest.approx(want[k], abs=1e-12)
    best = doc["best"]
    assert best["final_strict_many_to_one_accuracy"] == max(
        t["final_strict_many_to_one_accuracy"] for t in doc["trials"]
    )
    assert np.isfinite(best["learn_seconds"])
    # the default runner, this machine's processes (no Ray): the same trials
    local = tmp_path / "local"
    assert main([*argv, "--out", str(local)]) == 0
    trials = json.loads((local / "results.json").read_text())["trials"]
    for a, b in zip(doc["trials"], trials, strict=True):
        a.pop("learn_seconds"), b.pop("learn_seconds")
        assert a == b


def test_a_setting_given_twice_is_refused_not_overwritten() -> None:
    from agents.commands.settings import fixed_settings

    assert fixed_settings(["library.model=fhmm"]).library.model == "fhmm"
    with pytest.raises(SettingError, match="library.model is given twice"):
        fixed_settings(["library.model=hmm", "library.model=fhmm"])
