"""The command line runs end to end and writes what it says."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hhmm_gym.cli import main


def test_demo_recognises_primitives(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--no-video", "--out", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["primitives"] == ["AL", "AR", "BL", "BR", "SL", "SR"]
    assert report["test_segments"] == 72 - 6 * 4
    assert report["recognition_accuracy"] >= 0.95
    assert "confusion" in capsys.readouterr().out


def test_hmm_demo(tmp_path: Path) -> None:
    assert main(["hmm-demo", "--primitives", "3", "--test", "5", "--out", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["recognition_accuracy"] >= 0.9


def test_help_says_what_is_written(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["demo", "--help"])
    assert "report.json" in capsys.readouterr().out
