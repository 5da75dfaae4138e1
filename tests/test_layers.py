"""The import contract of the packages (top to bottom:
``service > experiments > sumo_scenarios | planner > solvers > models``): nothing imports upward or
sideways, and the core (models, solvers, planner) imports neither zenoh nor a plotting library.
Read from the source with ``ast``, so a lazy import inside a function counts too."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MAY_IMPORT = {
    "models": set(),
    "solvers": {"models"},
    "planner": {"models", "solvers"},
    "sumo_scenarios": {"models"},
    "experiments": {"models", "solvers", "planner", "sumo_scenarios"},
    "service": {"models", "solvers", "planner", "sumo_scenarios", "experiments"},
}
CORE_FORBIDDEN = ("zenoh", "matplotlib")


def _imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), filename=str(path))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.lineno, node.module))
    return out


@pytest.mark.parametrize("package", sorted(MAY_IMPORT))
def test_no_upward_imports(package):
    bad = []
    for path in sorted((ROOT / package).rglob("*.py")):
        for line, name in _imports(path):
            parts = name.split(".")
            if parts[0] == "riskgame" and len(parts) > 1:
                other = parts[1]
                if other != package and other not in MAY_IMPORT[package]:
                    bad.append(f"{path.relative_to(ROOT)}:{line} imports {name}")
            if package in ("models", "solvers", "planner") and parts[0] in CORE_FORBIDDEN:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {name} (core must not)")
    assert not bad, "\n".join(bad)
