"""The packages import downward only: agents -> envs -> hhmm_gym, and the core is free of Gymnasium and SB3.

Every import statement is read from the source (module level and inside functions alike), so a
late import cannot hide an upward dependency.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# what each package may not import, at any depth
FORBIDDEN = {
    "hhmm_gym": ("envs", "agents", "gymnasium", "stable_baselines3", "torch"),
    "envs": ("agents", "stable_baselines3", "torch"),
}


def imports(path: Path, root: Path = ROOT) -> list[tuple[int, str]]:
    """(line, module) of every import in a file; relative imports resolved against its package."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = path.relative_to(root).parent.parts
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                out.append((node.lineno, ".".join([*base, *([node.module] if node.module else [])])))
            else:
                out.append((node.lineno, node.module))
    return out


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_imports_go_downward_only(package):
    bad = []
    for path in sorted((ROOT / package).rglob("*.py")):
        for line, module in imports(path):
            top = module.split(".")[0]
            if top in FORBIDDEN[package]:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {module}")
    assert not bad, "upward or forbidden imports:\n" + "\n".join(bad)


def test_the_checker_sees_late_and_relative_imports(tmp_path):
    f = tmp_path / "hhmm_gym" / "upper" / "probe.py"
    f.parent.mkdir(parents=True)
    f.write_text("def f():\n    from agents import cli\n    from ..motion import Motion\n    import envs.x\n")
    found = imports(f, root=tmp_path)
    assert found == [(2, "agents"), (3, "hhmm_gym.motion"), (4, "envs.x")]
