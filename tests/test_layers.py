"""The package layering: lopoly above validator above pipeline, never an import upward.

Every import statement of every module counts (function-level ones too), read with ast, so a lazy
import cannot hide a dependency.
"""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("pipeline", "validator", "lopoly")  # each may import only the ones before it


def imported_packages(package: str) -> dict[str, list[str]]:
    """Project package -> ["path:line module", ...] of the imports of it in ``package``."""
    found: dict[str, list[str]] = {}
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"no modules in {package}/"
    for path in files:
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.split(".")[0]
                if top in LAYERS and top != package:
                    found.setdefault(top, []).append(f"{path.relative_to(ROOT)}:{node.lineno} {name}")
    return found


def test_no_package_imports_a_layer_above_it():
    upward = []
    for i, package in enumerate(LAYERS):
        for above in LAYERS[i + 1:]:
            upward += imported_packages(package).get(above, [])
    assert upward == []


def test_the_check_sees_imports():
    # lopoly's CLI imports both layers below it; a check that finds nothing there finds nothing anywhere
    found = imported_packages("lopoly")
    assert "pipeline" in found and "validator" in found
