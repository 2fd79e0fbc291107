"""The README's map of what each layer may import, checked on the source: the drivers and the
simulated backends never import the runtime, and the shared pieces at the top of ``nfdrive/``
import no layer above them (so that any layer may use them)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

#: The shared pieces and the only nfdrive modules each may import.
SHARED = {
    "nfdrive/schema.py": {"nfdrive.errors"},
    "nfdrive/geometry.py": {"nfdrive.interfaces"},
    "nfdrive/closing.py": set(),
    "nfdrive/resources.py": set(),
}


def _imports(path: Path) -> set[str]:
    """Every module ``path`` imports, at the top or inside a function."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            found.add(node.module)
            found.update(f"{node.module}.{alias.name}" for alias in node.names)
    return found


def _backends() -> list[Path]:
    drivers = sorted((ROOT / "drivers").rglob("*.py"))
    sim = [p for p in sorted((ROOT / "sim").rglob("*.py")) if "emulators" not in p.parts]
    return drivers + sim


@pytest.mark.parametrize("path", _backends(), ids=lambda p: str(p.relative_to(ROOT)))
def test_drivers_and_simulated_backends_never_import_the_runtime(path: Path) -> None:
    runtime = sorted(m for m in _imports(path) if m.startswith("nfdrive.runtime"))
    assert not runtime, f"{path.relative_to(ROOT)} imports {runtime}"


@pytest.mark.parametrize("name", sorted(SHARED))
def test_shared_pieces_import_no_layer_above(name: str) -> None:
    modules = {m for m in _imports(ROOT / name) if m.split(".")[0] == "nfdrive"}
    allowed = SHARED[name]
    # ``from nfdrive.errors import ConfigError`` names the module and the module plus the name.
    above = sorted(m for m in modules if not any(m == a or m.startswith(a + ".") for a in allowed))
    assert not above, f"{name} imports {above}"
