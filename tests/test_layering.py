"""The tree's import rule, read from the source: ``sim_bridge`` imports from ``autopilot`` only its
shared core and the wire contract, never the flight computer's control code; the core and the wire
layer import nothing above them; ``autopilot`` imports neither ``sim_bridge`` nor ``tools``. The
command line is one front door, ``tools/cli``: no other module imports argparse, the library
(everything else in the three packages) neither imports the front door nor the progress bars nor
prints, and ``bench/`` uses the library, never the front door. And the module-level imports of the
three packages form no cycle, so no import has to hide in a function."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _imports(path: Path) -> set[str]:
    """Every module a file imports, absolute, wherever the import stands (functions included)."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
            out.update(f"{node.module}.{alias.name}" for alias in node.names)
    return out


def _ours(modules: set[str]) -> set[str]:
    return {m for m in modules if m.split(".")[0] in ("autopilot", "sim_bridge", "tools")}


def _allowed(module: str, prefixes: tuple[str, ...]) -> bool:
    return any(module == p or module.startswith(p + ".") for p in prefixes)


RULES = {
    "sim_bridge": ("sim_bridge", "autopilot.core", "autopilot.wire"),
    "autopilot/core": ("autopilot.core",),
    "autopilot/wire": ("autopilot.core", "autopilot.wire"),
    # the protocols see the vehicle through VehicleState, never the flight-computer process
    "autopilot/gcs": ("autopilot.core", "autopilot.wire", "autopilot.gcs", "autopilot.params",
                      "autopilot.vehicle.modes", "autopilot.vehicle.state"),
    # the loop knows nothing of the vehicle around it, its links or its ground stations, only the frames it reads
    "autopilot/loop": ("autopilot.core", "autopilot.loop", "autopilot.laws", "autopilot.params",
                       "autopilot.wire.frames"),
    "autopilot": ("autopilot",),
}


@pytest.mark.parametrize("folder", RULES)
def test_each_layer_imports_only_what_is_below_it(folder):
    allowed = RULES[folder]
    files = sorted((ROOT / folder).rglob("*.py"))
    assert files
    bad = {f"{f.relative_to(ROOT)}: {m}" for f in files for m in _ours(_imports(f))
           if not _allowed(m, allowed) and not (folder == "autopilot" and m == "autopilot")}
    # from-imports of names (``from autopilot.core import units``) give ``autopilot.core.units``: fine.
    assert not bad, "imports across the layering rule:\n" + "\n".join(sorted(bad))


def test_the_rule_catches_a_forbidden_import(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("def f():\n    from autopilot.loop.pitch_loop import PitchLoop\n")
    assert not all(_allowed(m, RULES["sim_bridge"]) for m in _ours(_imports(probe)))


# --- the front door: tools/cli ------------------------------------------------------------------

FRONT_DOOR = ROOT / "tools" / "cli"


def _library_files() -> list[Path]:
    """Every .py file of autopilot, sim_bridge and tools outside the front door ``tools/cli``."""
    return [f for p in ("autopilot", "sim_bridge", "tools") for f in sorted((ROOT / p).rglob("*.py"))
            if FRONT_DOOR not in f.parents]


def _prints(path: Path) -> list[int]:
    """The lines where a file uses the built-in ``print`` (called, or passed on as a value)."""
    return [node.lineno for node in ast.walk(ast.parse(path.read_text(), str(path)))
            if isinstance(node, ast.Name) and node.id == "print"]


def test_only_the_front_door_imports_argparse():
    files = _library_files()
    assert len(files) > 50 and not any(f.name == "options.py" for f in files)
    bad = sorted(str(f.relative_to(ROOT)) for f in files if "argparse" in _imports(f))
    assert not bad, "argparse outside tools/cli:\n" + "\n".join(bad)


def test_the_library_never_imports_the_front_door_nor_draws_progress_bars():
    front = ("tools.cli", "tools.progress")
    bars = ROOT / "tools" / "progress.py"  # the rich bars themselves: the front door hands them to the library
    bad = sorted(f"{f.relative_to(ROOT)}: {m}" for f in _library_files() if f != bars
                 for m in _imports(f) if _allowed(m, front))
    assert not bad, "the library imports the command line:\n" + "\n".join(bad)


def test_the_library_never_prints():
    bad = sorted(f"{f.relative_to(ROOT)}:{line}" for f in _library_files() for line in _prints(f))
    assert not bad, "print in the library (return values, a log= callable or warnings instead):\n" + "\n".join(bad)


def test_bench_uses_the_library_not_the_front_door():
    files = sorted((ROOT / "bench").rglob("*.py"))
    assert files
    bad = sorted(f"{f.relative_to(ROOT)}: {m}" for f in files for m in _imports(f) if _allowed(m, ("tools.cli",)))
    assert not bad, "bench imports the command line:\n" + "\n".join(bad)


def test_the_front_door_rules_catch_what_they_forbid(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("import argparse\n\ndef f(log=print):\n    from tools.cli.options import sysid\n")
    assert "argparse" in _imports(probe) and _allowed("tools.cli.options", ("tools.cli",))
    assert _prints(probe) == [3]
    probe.write_text("from tools import cli\n")
    assert "tools.cli" in _imports(probe)


# --- no import cycle ---------------------------------------------------------------------------

PACKAGES = ("autopilot", "sim_bridge", "tools")


def _module_name(path: Path, root: Path) -> str:
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _type_checking_only(node: ast.AST) -> bool:
    test = node.test if isinstance(node, ast.If) else None
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _top_level_imports(tree: ast.Module, package: str) -> set[str]:
    """The modules a file imports when it is imported: statements at module level, inside ``if``,
    ``try`` and ``with`` blocks too, but not in functions, classes or ``if TYPE_CHECKING:``. A
    from-import names ``module.name`` as well (``from autopilot.core import units``); relative
    imports are resolved against ``package``."""
    out: set[str] = set()
    stack: list[ast.stmt] = list(tree.body)
    while stack:
        node = stack.pop()
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            out.add(base)
            out.update(f"{base}.{alias.name}" for alias in node.names)
        elif isinstance(node, ast.If) and _type_checking_only(node):
            stack.extend(node.orelse)
        elif isinstance(node, ast.If | ast.Try | ast.With):
            for field in ("body", "orelse", "finalbody", "handlers"):
                stack.extend(getattr(node, field, []))
        elif isinstance(node, ast.ExceptHandler):
            stack.extend(node.body)
    return out


def import_graph(root: Path, packages: tuple[str, ...] = PACKAGES) -> dict[str, set[str]]:
    """Module -> the project modules it imports at module level (``_top_level_imports``)."""
    files = {_module_name(f, root): f for p in packages for f in sorted((root / p).rglob("*.py"))}
    graph: dict[str, set[str]] = {}
    for name, path in files.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        imported = _top_level_imports(ast.parse(path.read_text(), str(path)), package)
        graph[name] = {m for m in imported if m in files and m != name}
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as [a, b, ..., a], or None (depth-first search, white/grey/black)."""
    state: dict[str, int] = {}
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return [*path[path.index(nxt):], nxt]
            if nxt not in state and (cycle := visit(nxt)) is not None:
                return cycle
        path.pop()
        state[node] = 2
        return None

    for start in sorted(graph):
        if start not in state and (cycle := visit(start)) is not None:
            return cycle
    return None


def test_module_level_imports_form_no_cycle():
    graph = import_graph(ROOT)
    assert {"autopilot.vehicle.flight_computer", "autopilot.gcs.station", "tools.cli", "sim_bridge.world"} <= set(graph)
    assert "autopilot.gcs.station" in graph["autopilot.vehicle.flight_computer"]
    cycle = find_cycle(graph)
    assert cycle is None, "module-level import cycle: " + " -> ".join(cycle)


def test_the_cycle_check_catches_a_cycle_and_ignores_function_level_imports(tmp_path):
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from pkg.b import g\n\ndef f():\n    return g()\n")
    (pkg / "b.py").write_text("def g():\n    from pkg import a\n    return a\n")
    (pkg / "c.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pkg import a\n")
    assert find_cycle(import_graph(tmp_path, ("pkg",))) is None  # b's import of a is in a function
    (pkg / "b.py").write_text("try:\n    from . import c\nexcept ImportError:\n    c = None\n")
    (pkg / "c.py").write_text("import pkg.a\n")
    assert find_cycle(import_graph(tmp_path, ("pkg",))) == ["pkg.a", "pkg.b", "pkg.c", "pkg.a"]
    assert find_cycle({"x": {"y"}, "y": {"z"}, "z": set()}) is None
    assert find_cycle({"x": {"x"}}) == ["x", "x"]
