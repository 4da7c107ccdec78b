"""The README: short, its test command the one CI runs, its API tour runnable."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def test_the_readme_shows_the_test_command_ci_runs():
    ci = re.search(r'^TEST_COMMAND="(.*)"$', (ROOT / ".ci" / "run").read_text(), re.M)
    assert ci, ".ci/run no longer sets TEST_COMMAND"
    shown = README.split("<!-- test-command", 1)[1].split("```bash\n", 1)[1].split("\n", 1)[0]
    assert shown == ci.group(1)


def test_the_readme_is_short_and_its_links_resolve():
    assert len(README.splitlines()) <= 200
    for target in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", README):
        if not target.startswith("http"):
            assert (ROOT / target).exists(), f"README links to missing {target}"


def test_the_api_tour_runs(tmp_path):
    code = README.split("```python\n", 1)[1].split("```", 1)[0]
    assert "../shared/data/cmu/" in code
    # run where it writes (learner.npz) into a scratch folder, the data found as from the checkout
    code = code.replace("../shared/data/cmu/", str(ROOT.parent / "shared" / "data" / "cmu") + "/")
    script = tmp_path / "tour.py"
    script.write_text(code)
    r = subprocess.run(
        [sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=300
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert "P0" in r.stdout  # the primitives it learned
    assert (tmp_path / "learner.npz").is_file() and not (ROOT / "learner.npz").exists()
