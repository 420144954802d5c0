"""The layering of docs/design.md §1, checked on the source: imports point down, the library never imports the
command line, and no module uses another module's private names."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOURCES = sorted(p for d in ("toolkit", "converters") for p in (ROOT / d).rglob("*.py"))

BASE = {"toolkit.model", "toolkit.conventions", "toolkit.errors", "toolkit.inputs", "toolkit.progress",
        "toolkit.safe_output", "toolkit.streams", "toolkit.limits", "toolkit.thread_pool",
        "toolkit.conventions_kernel"}
"""The base layer: imports nothing of gyrofree but itself."""
LAYER = {
    "base": 0,
    "toolkit.archive": 1,
    "work": 2,
    "toolkit.pipeline": 3,
    "front": 4,
}
FRONT = {"toolkit.cli", "toolkit.api", "toolkit"}
STAGES = {"toolkit.pipeline", "toolkit.study"}

# Private names used across modules, each to be made public where it has a home (issue 15): none today.  The
# test fails on a new one, and on a listed one once it is gone (so the list only shrinks).
KNOWN_PRIVATE: set[tuple[str, str]] = set()


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def package_of(module: str) -> str:
    """``toolkit.archive.reader`` -> ``toolkit.archive``; top-level modules are their own package."""
    parts = module.split(".")
    if parts[0] == "converters":
        return "converters"
    return ".".join(parts[:2])


def layer(module: str) -> int:
    pkg = package_of(module)
    if pkg in BASE:
        return LAYER["base"]
    if pkg == "toolkit.archive":
        return LAYER["toolkit.archive"]
    if pkg in STAGES:
        return LAYER["toolkit.pipeline"]
    if pkg in FRONT:
        return LAYER["front"]
    return LAYER["work"]


def imports(path: Path) -> list[tuple[str, list[str]]]:
    """``(module imported, names taken from it)`` of every import in ``path`` (at any depth)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out += [(a.name, []) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append((node.module, [a.name for a in node.names]))
    return out


def ours(module: str) -> bool:
    return module.split(".")[0] in ("toolkit", "converters")


EDGES = [(module_name(p), target, names) for p in SOURCES for target, names in imports(p) if ours(target)]


def test_the_sources_were_found():
    assert len(SOURCES) > 50 and any(m == "toolkit.pipeline.convert" for m, _, _ in EDGES)


def test_nothing_below_the_command_line_imports_it():
    bad = sorted({(m, t) for m, t, _ in EDGES if t.startswith("toolkit.cli") and not m.startswith("toolkit.cli")})
    assert bad == []


@pytest.mark.parametrize("lower", ["converters", "toolkit.archive", "toolkit.estimators", "toolkit.metrics"])
def test_libraries_do_not_import_stages_or_front_ends(lower):
    bad = sorted({(m, t) for m, t, _ in EDGES if package_of(m) == lower and t != "toolkit"
                  and layer(t) >= LAYER["toolkit.pipeline"]})
    assert bad == []


def test_imports_point_down():
    """A module imports its own layer (the work layer's packages use each other: processing uses estimators,
    the view uses metrics), the root package (``__version__``) or a lower layer, never a higher one."""
    bad = []
    for m, t, _ in EDGES:
        if package_of(m) == package_of(t) or t == "toolkit":
            continue
        if layer(t) > layer(m):
            bad.append((m, t))
    assert sorted(set(bad)) == []


def test_no_module_imports_a_private_name_of_another():
    found = set()
    for m, t, names in EDGES:
        for n in names:
            if n.startswith("_") and not n.startswith("__") and t != m:
                found.add((m, f"{t}.{n}"))
    assert found - KNOWN_PRIVATE == set(), "new private imports: make the name public where it has a home"
    assert KNOWN_PRIVATE - found == set(), "fixed: remove these from KNOWN_PRIVATE"
