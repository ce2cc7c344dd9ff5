"""The validator's modules import each other without a cycle (module- and function-level imports;
those under ``if TYPE_CHECKING:`` never run and are left out)."""
from __future__ import annotations

import ast
import importlib
from pathlib import Path


def _modules(package: str) -> dict[str, Path]:
    root = Path(importlib.import_module(package).__file__).parent
    out = {}
    for f in sorted(root.rglob("*.py")):
        parts = (package,) + f.relative_to(root).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = f
    return out


def import_graph(package: str = "validator") -> dict[str, set[str]]:
    """``package``'s module -> the modules of ``package`` it imports (a submodule import also runs
    its packages)."""
    mods = _modules(package)
    graph = {}
    for mod, f in mods.items():
        tree = ast.parse(f.read_text(encoding="utf-8"))
        typing_only = {id(n) for t in ast.walk(tree) if isinstance(t, ast.If) and "TYPE_CHECKING" in ast.unparse(t.test)
                       for n in ast.walk(t)}
        here = mod.split(".") if f.name == "__init__.py" else mod.split(".")[:-1]
        deps = set()
        for n in ast.walk(tree):
            if id(n) in typing_only or not isinstance(n, (ast.Import, ast.ImportFrom)):
                continue
            if isinstance(n, ast.Import):
                names = [a.name for a in n.names]
            else:
                base = ".".join(here[: len(here) - n.level + 1] + ([n.module] if n.module else [])) if n.level \
                    else n.module
                names = [base] + [f"{base}.{a.name}" for a in n.names]
            for name in names:
                while name and name not in mods:
                    name = name.rpartition(".")[0]
                while name.startswith(package + ".") and not mod.startswith(name + "."):
                    deps.add(name)
                    name = name.rpartition(".")[0]
        graph[mod] = deps - {mod}
    return graph


def cycle_from(graph: dict[str, set[str]], start: str) -> list[str] | None:
    """A path start -> ... -> start through graph, or None."""
    stack, seen = [(start, [start])], set()
    while stack:
        node, path = stack.pop()
        for nxt in graph.get(node, ()):
            if nxt == start:
                return path + [start]
            if nxt not in seen:
                seen.add(nxt)
                stack.append((nxt, path + [nxt]))
    return None


def test_no_import_cycle_inside_the_validator():
    graph = import_graph()
    assert "validator.detectors.base" in graph and "validator.findings" in graph["validator.report"]
    cycles = [c for c in (cycle_from(graph, m) for m in sorted(graph)) if c]
    assert not cycles, cycles


def test_the_cycle_check_finds_a_ring():
    assert cycle_from({"a": {"b"}, "b": {"c"}, "c": {"a"}}, "a") == ["a", "b", "c", "a"]
    assert cycle_from({"a": {"b"}, "b": set()}, "a") is None
