"""Every script in scripts/ starts: its imports resolve and ``--help`` explains it (a refactor of the
library once left four of them failing at import, which no other test ran)."""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

import pytest

FOLDER = Path(__file__).resolve().parents[1] / "scripts"
SCRIPTS = sorted(FOLDER.glob("*.py"))


def test_there_are_scripts() -> None:
    assert len(SCRIPTS) >= 10


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_a_script_answers_help(script: Path, monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    monkeypatch.syspath_prepend(str(FOLDER))  # scripts import one another, as `python scripts/x.py` does
    monkeypatch.setattr(sys, "argv", [str(script), "--help"])
    with pytest.raises(SystemExit) as done:
        runpy.run_path(str(script), run_name="__main__")
    assert done.value.code in (0, None)
    out = capsys.readouterr().out
    assert "usage:" in out and len(out.splitlines()) >= 3


@pytest.mark.parametrize(
    "script, argv, says",
    [
        ("eval_primitives.py", ["--set", "tightness=-1"], "LibraryConfig.tightness must be > 0"),
        ("eval_primitives.py", ["--set", "tightness"], "--set NAME=VALUE"),
        ("eval_primitives.py", ["--set", "nosuch=1"], "LibraryConfig has no field 'nosuch'"),
        ("eval_cmu.py", ["--grid", "library.tightness=0.5,-1"], "LibraryConfig.tightness must be > 0"),
        ("eval_cmu.py", ["--set", "library.nosuch=1"], "LibraryConfig has no field 'nosuch'"),
        ("eval_cross_subject.py", ["--set", "library.tightness=-1"], "LibraryConfig.tightness must be > 0"),
    ],
)
def test_an_evaluation_refuses_a_bad_setting_in_one_line_before_it_runs(
    script: str, argv: list[str], says: str, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    path = FOLDER / script
    monkeypatch.syspath_prepend(str(FOLDER))
    monkeypatch.setattr(sys, "argv", [str(path), *argv])
    with pytest.raises(SystemExit) as done:
        runpy.run_path(str(path), run_name="__main__")
    assert done.value.code == 2
    assert says in capsys.readouterr().err
