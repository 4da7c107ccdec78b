"""The codec is generic: what a file holds of an object is what its class declares in ``_saved``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hhmm_gym import persistence
from hhmm_gym.persistence import FormatError, load_state, save_state
from hhmm_gym.saving import Saved
from hhmm_gym.state_checks import class_name

KIND = "hhmm-gym-test-saving"
RESTORED: list[object] = []


def _check(f, obj) -> None:
    f.num("gain", positive=True)
    f.array("weights", (None,))
    f.int("count")


class Counter2:
    """A class declared as saved classes are, to exercise each part of the declaration."""

    _saved = Saved(
        attributes={"gain", "weights", "count"},
        caches={"_scratch"},
        renamed={"scale": "gain"},
        dropped={"obsolete"},
        legacy={"count": 7},
        check=_check,
        restore=lambda obj: RESTORED.append(obj),
    )

    def __init__(self) -> None:
        self.gain = 2.0
        self.weights = np.arange(3.0)
        self.count = 1
        self._scratch = object()  # a cache: not written, and not picklable by this codec either


@pytest.fixture
def allowed(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(persistence, "CLASSES", [*persistence.CLASSES, class_name(Counter2())])


def _entries(path: Path) -> dict:
    return json.loads(np.load(path)["__meta__"].tobytes())["state"]


def _rewrite(path: Path, attrs: dict) -> None:
    """The same file with the object's attribute entries replaced (an 'older' file)."""
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(arrays["__meta__"].tobytes())
    meta["state"]["attrs"] = attrs
    arrays["__meta__"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    np.savez(path, **arrays)


def test_a_declared_class_round_trips_without_its_caches_and_is_restored(tmp_path: Path, allowed) -> None:
    path = save_state(Counter2(), tmp_path / "c.npz", KIND, 1)
    assert set(_entries(path)["attrs"]) == {"gain", "weights", "count"}
    RESTORED.clear()
    obj = load_state(path, KIND, 1)
    assert (obj.gain, obj.count, obj.weights.tolist()) == (2.0, 1, [0.0, 1.0, 2.0])
    assert not hasattr(obj, "_scratch") and RESTORED == [obj]


def test_an_older_files_entries_are_renamed_dropped_and_filled(tmp_path: Path, allowed) -> None:
    path = save_state(Counter2(), tmp_path / "c.npz", KIND, 1)
    attrs = _entries(path)["attrs"]
    _rewrite(path, {"scale": attrs["gain"], "weights": attrs["weights"], "obsolete": 3})
    obj = load_state(path, KIND, 1)
    assert (obj.gain, obj.count) == (2.0, 7)  # "scale" read as gain; count from legacy; obsolete gone
    assert not hasattr(obj, "obsolete") and not hasattr(obj, "scale")


def test_what_the_class_does_not_declare_is_refused_on_save_and_on_load(tmp_path: Path, allowed) -> None:
    obj = Counter2()
    obj.extra = 1
    with pytest.raises(TypeError, match=r"attribute\(s\) \['extra'\].*_saved.attributes"):
        save_state(obj, tmp_path / "x.npz", KIND, 1)
    path = save_state(Counter2(), tmp_path / "c.npz", KIND, 1)
    _rewrite(path, {**_entries(path)["attrs"], "extra": 1})
    with pytest.raises(FormatError, match=r"unknown attribute\(s\) \['extra'\]"):
        load_state(path, KIND, 1)


def test_the_declared_check_runs_on_load_and_names_the_field(tmp_path: Path, allowed) -> None:
    path = save_state(Counter2(), tmp_path / "c.npz", KIND, 1)
    _rewrite(path, {**_entries(path)["attrs"], "gain": -1})
    with pytest.raises(FormatError, match=r"Counter2\.gain must be a .*number > 0"):
        load_state(path, KIND, 1)


def test_a_class_outside_the_allow_list_is_never_written_or_built(tmp_path: Path) -> None:
    with pytest.raises(TypeError, match="not in hhmm_gym.persistence.CLASSES"):
        save_state(Counter2(), tmp_path / "c.npz", KIND, 1)


def test_every_listed_class_declares_its_state_or_is_a_dataclass() -> None:
    import dataclasses

    for name in persistence.CLASSES:
        cls = persistence._class(name)
        saved = getattr(cls, "_saved", None)
        assert isinstance(saved, Saved) or dataclasses.is_dataclass(cls), name
        if isinstance(saved, Saved) and not dataclasses.is_dataclass(cls):
            assert saved.attributes, f"{name} declares no attributes"


def test_a_declaration_cannot_save_a_cache() -> None:
    with pytest.raises(ValueError, match="both saved and caches"):
        Saved(attributes={"a", "b"}, caches={"b"})


@pytest.mark.parametrize("cls", ["GaussianHMM", "GMMHMM", "FactorialHMM"])
def test_an_unfitted_model_saves_loads_unfitted_and_then_fits(tmp_path: Path, cls: str) -> None:
    from hhmm_gym import hmm

    model = getattr(hmm, cls)(n_states=3, random_state=1)
    path = save_state(model, tmp_path / "m.npz", "hhmm-gym-test-model", 1)
    again = load_state(path, "hhmm-gym-test-model", 1)
    assert type(again) is type(model) and not again.is_fitted
    assert {k: v for k, v in vars(again).items() if k != "_checked"} == {
        k: v for k, v in vars(model).items() if k != "_checked"
    }
    rng = np.random.default_rng(0)
    seqs = [np.cumsum(rng.normal(size=(40, 2)), axis=0) for _ in range(4)]
    again.fit(seqs)
    assert np.isfinite(again.log_likelihood(seqs)).all()


def test_a_gaussian_model_with_one_learned_array_unset_is_refused_naming_it(tmp_path: Path) -> None:
    from hhmm_gym.hmm import GaussianHMM

    rng = np.random.default_rng(0)
    model = GaussianHMM(n_states=3, random_state=1).fit([rng.normal(size=(40, 2)) for _ in range(4)])
    model.means_ = None
    path = save_state(model, tmp_path / "m.npz", "hhmm-gym-test-model", 1)
    with pytest.raises(FormatError, match="means_ is None while"):
        load_state(path, "hhmm-gym-test-model", 1)
