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


# Inside pipeline: the rooms a module of each sub-package may import besides its own room and the
# top-level modules (config, schema, scene, constants, errors, checks, presets). The stages follow
# the data flow (mesh -> simplify -> surface -> bake -> export / environment); compute (compiled
# kernels, threads, Embree queries) is what they run on; run drives them all and nothing imports it.
STAGE_ROOMS = {
    "compute": set(),
    "mesh": {"compute"},
    "simplify": {"mesh", "compute"},
    "surface": {"mesh", "compute"},
    "bake": {"mesh", "surface", "compute"},
    "export": {"mesh", "bake", "compute"},
    "environment": {"mesh", "export", "compute"},
}
RUN = "run"


def pipeline_imports() -> list[tuple[str, str, str]]:
    """(room of the importing module, room imported, "path:line module") for every import inside
    pipeline; a room is a sub-package's name, or "" for a top-level module of pipeline."""
    out = []
    for path in sorted((ROOT / "pipeline").rglob("*.py")):
        parts = path.relative_to(ROOT).with_suffix("").parts  # ("pipeline", room?, module)
        room = parts[1] if len(parts) > 2 else ""
        package = parts[:-1] if path.name != "__init__.py" else parts[:-1]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = ".".join(package[: len(package) - node.level + 1] + ((node.module,) if node.module else ())) \
                    if node.level else node.module
                targets = [f"{base}.{a.name}" for a in node.names]
            else:
                continue
            for target in targets:
                t = target.split(".")
                if t[0] != "pipeline" or len(t) < 2:
                    continue
                sub = t[1] if (ROOT / "pipeline" / t[1]).is_dir() else ""
                out.append((room, sub, f"{path.relative_to(ROOT)}:{node.lineno} {target}"))
    return out


def test_pipeline_rooms_keep_their_direction():
    imports = pipeline_imports()
    rooms = {p.name for p in (ROOT / "pipeline").iterdir() if (p / "__init__.py").exists()}
    assert rooms == set(STAGE_ROOMS) | {RUN}, rooms  # a new sub-package gets its row in STAGE_ROOMS
    wrong = [where for room, sub, where in imports
             if sub and sub != room and room != RUN and (room == "" or sub not in STAGE_ROOMS[room])]
    assert wrong == []


def test_the_direction_check_sees_imports():
    pairs = {(room, sub) for room, sub, _ in pipeline_imports()}
    # the runner imports every stage, the bake its surface and compute, a top-level module another
    assert {("run", "mesh"), ("run", "bake"), ("run", "environment"), ("bake", "surface"), ("bake", "compute"),
            ("mesh", "mesh"), ("", "")} <= pairs
