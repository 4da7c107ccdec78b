"""scripts/eval_cmu.py on the first seconds of two CMU trials: both protocols, baselines, JSON."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "cmu"
sys.path.insert(0, str(ROOT / "scripts"))
import eval_cmu  # noqa: E402

pytestmark = pytest.mark.skipif(not (DATA / "13_29.amc").exists(), reason="needs ../shared/data/cmu")


@pytest.fixture(scope="module")
def two(tmp_path_factory):
    d = tmp_path_factory.mktemp("cmu")
    (d / "labels").mkdir()
    for name in ("13_29", "14_14"):
        (d / f"{name}.amc").symlink_to(DATA / f"{name}.amc")
        (d / "labels" / f"{name}.txt").symlink_to(DATA / "labels" / f"{name}.txt")
    return d


def keys(obj):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield k
            yield from keys(v)
    elif isinstance(obj, list):
        for v in obj:
            yield from keys(v)


def test_both_protocols_with_baselines(two, tmp_path):
    out = tmp_path / "eval.json"
    md = tmp_path / "eval.md"
    eval_cmu.main(
        ["--data", str(two), "--max-seconds", "25", "--json", str(out), "--markdown", str(md)]
        + ["--grid", "library.tightness=0.8,0.9", "--plots", str(tmp_path / "plots")]
    )
    pngs = sorted(p.name for p in (tmp_path / "plots").glob("*.png"))  # the first setting's cases
    assert pngs == [f"labels_{proto}_{n}.png" for proto in ("alone", "in_turn") for n in ("13_29", "14_14")]
    doc = json.loads(out.read_text())
    assert len(doc["results"]) == 2
    rows = [line for line in md.read_text().splitlines() if line.startswith("| ")]
    assert sum(r.startswith("| alone ") or r.startswith("| in turn ") for r in rows) == 4
    assert sum(r.startswith("| tightness=") for r in rows) == 2
    assert doc["recordings"] == ["13_29", "14_14"]
    res = doc["results"][0]
    assert [c["recording"] for c in res["alone"]] == ["13_29", "14_14"]
    assert [c["recording"] for c in res["in_turn"]] == ["13_29", "14_14"]
    assert res["in_turn"][0]["streamed_before"] == ["14_14"]
    for case in res["alone"] + res["in_turn"]:
        for part in ("online", "final", "kmeans", "ruptures_kmeans"):
            s = case[part]
            assert 0 <= s["strict_many_to_one_accuracy"] <= s["many_to_one_accuracy"] <= 1
            assert s["strict_hamming"] >= s["hamming"] - 1e-12
        assert case["kmeans"]["unknown_fraction"] == 0  # baselines label every frame
        pf = case["per_frame"]  # the movement in progress, labelled at each frame
        assert 0 <= pf["strict_many_to_one_accuracy"] <= pf["many_to_one_accuracy"] <= 1
        for lat in (pf["repetition_latency"], pf["bout_latency"]):
            assert lat["n"] > 0 and 0 <= lat["reached"] <= 1
            assert lat["median_s"] is None or lat["median_s"] >= 0
        assert case["n_primitives"] == len(case["primitives"])
        assert case["primitives_per_exercise"] == case["n_primitives"] / case["exercises_watched"]
        # the confusion rows are fractions of each exercise's frames
        for row in case["final_confusion"].values():
            assert sum(row.values()) == pytest.approx(1, abs=1e-3)
    # the exercises of the first 25 s: what each protocol watched (alone one trial, in turn both)
    first = {r["name"]: r for r in eval_cmu.load_recordings(two, 25)}
    for c in res["alone"]:
        assert c["exercises_watched"] == len(eval_cmu.exercises([first[c["recording"]]]))
    both = len(eval_cmu.exercises(list(first.values())))
    assert both > max(c["exercises_watched"] for c in res["alone"])  # the two trials differ in what they hold
    assert all(c["exercises_watched"] == both for c in res["in_turn"])
    assert all(re.fullmatch(r"[a-z0-9_]+|P\d+(:\S+)?|unknown|[A-Z][A-Za-z]+", k) for k in keys(res))
    assert all(re.fullmatch(r"[a-z0-9_]+", k) for k in res["summary"])
    # the per-frame filter run afresh over the final library, in the summary and the table
    again = [c["per_frame_final_library"]["strict_many_to_one_accuracy"] for c in res["in_turn"]]
    key = "in_turn_per_frame_final_library_strict_many_to_one_accuracy"
    assert res["summary"][key + "_min"] == pytest.approx(min(again))
    assert res["summary"][key + "_mean"] == pytest.approx(np.mean(again))
    row = next(r for r in rows if r.startswith("| in turn 13_29 "))
    assert row.split("|")[7].strip() == f"{again[0]:.2f}"


def test_strict_scores_and_baselines_on_known_labels():
    true = np.repeat([0, 1, 2], 60)
    F = np.repeat(np.eye(3), 60, axis=0) + np.random.default_rng(0).normal(0, 0.01, (180, 3))
    b = eval_cmu.baselines(F, true, 3)
    assert b["kmeans"]["strict_many_to_one_accuracy"] == 1.0
    assert b["ruptures_kmeans"]["strict_hamming"] == pytest.approx(0, abs=0.03)


def test_a_missing_folder_is_a_clear_error(tmp_path):
    with pytest.raises(SystemExit, match="no AMC files"):
        eval_cmu.main(["--data", str(tmp_path)])


def test_settings_on_two_processes_and_shared_beginnings_give_what_one_at_a_time_gives(two):
    recs = eval_cmu.load_recordings(two, 15)
    points = [{"library.tightness": 0.8}, {"library.tightness": 0.9}]
    serial = eval_cmu.run_points(recs, points, jobs=1)
    parallel = eval_cmu.run_points(recs, points, jobs=2)
    for a, b in zip(serial, parallel, strict=True):
        a.pop("seconds"), b.pop("seconds")
    assert serial == parallel
    # the in-turn case that began where the other recording's alone run left off: as if streamed afresh
    cfg = eval_cmu.learner_config(points[0])
    lr = eval_cmu.IncrementalHHMMLearner(cfg)
    eval_cmu.stream_recording(lr, recs[0])
    start = eval_cmu.stream_recording(lr, recs[1])
    lr.flush()
    fresh = eval_cmu.case(lr, recs[1], start, 0, recs)
    shared = serial[0]["in_turn"][1]
    assert shared["streamed_before"] == [recs[0]["name"]]
    for part in ("online", "per_frame", "final", "n_primitives"):
        assert shared[part] == fresh[part]
