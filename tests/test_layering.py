"""The tree's import rule, read from the source: ``sim_bridge`` imports from ``autopilot`` only its
shared core and the wire contract, never the flight computer's control code; the core and the wire
layer import nothing above them; ``autopilot`` imports neither ``sim_bridge`` nor ``tools``."""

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
    probe.write_text("def f():\n    from autopilot.pitch_loop import PitchLoop\n")
    assert not all(_allowed(m, RULES["sim_bridge"]) for m in _ours(_imports(probe)))
