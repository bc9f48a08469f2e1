"""The package's layers: which part of `skyseg_edge` may import which (docs/architecture.md).

Every import of the package is read from the source (also those inside functions), so an arrow
the table does not allow fails here before it becomes a cycle or a leak.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "skyseg_edge"

#: Each part of the package and the parts it may import. Foundations first; the command line last.
ALLOWED: dict[str, set[str]] = {
    "__init__": set(),
    "atomic": set(),
    "certs": set(),
    "arguments": {"atomic"},
    "mission_file": {"arguments", "presets"},
    "progress": set(),
    "provenance": set(),
    "protocol": set(),
    "data": {"atomic"},
    "metrics": {"data"},
    "models": {"atomic", "data"},
    "adapt": {"config", "models", "protocol"},
    "selection": {"data", "metrics"},
    "fusion": set(),
    "emulation": {"arguments", "models", "protocol", "data", "atomic"},
    "config": {"arguments", "data", "fusion", "protocol", "selection"},
    "world": {"atomic", "config", "data"},
    "presets": {"config", "protocol"},
    "pipeline": {"adapt", "config", "data", "fusion", "models", "protocol", "selection"},
    "transport": {"certs", "emulation", "protocol"},
    "recording": {"data", "protocol", "transport"},
    "report": {"data", "nodes"},
    "live": {"data"},
    "training": {"adapt", "atomic", "data", "metrics", "models", "progress", "provenance"},
    "evaluation": {"config", "data", "emulation", "fusion", "metrics", "models", "pipeline", "progress",
                   "protocol", "provenance", "selection", "world", "atomic"},
    "nodes": {"adapt", "arguments", "atomic", "certs", "config", "data", "emulation", "metrics", "models", "pipeline",
              "presets", "progress", "protocol", "recording", "live", "status", "transport", "world"},
    "status": {"atomic"},
    "netns": {"atomic", "emulation", "mission_file", "status"},
    "health": {"transport"},
    "image": set(),
    "commands": {"arguments", "config", "data", "emulation", "evaluation", "models", "netns", "nodes", "pipeline",
                 "progress", "protocol", "training", "transport", "world", "atomic", "provenance", "health",
                 "certs", "image", "mission_file", "recording", "report"},
    "cli": {"arguments", "commands", "mission_file"},
    "__main__": {"cli"},
}
#: Third-party packages only one part may import.
CONFINED = {"zenoh": "transport"}


def part_of(path: Path) -> str:
    return path.relative_to(PACKAGE).with_suffix("").parts[0]


def imports_of(path: Path) -> set[str]:
    """Every module `path` imports, absolute names."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module == "skyseg_edge":
            for alias in node.names:  # `from skyseg_edge import cli`, or a name of the package's __init__
                is_module = (PACKAGE / alias.name).is_dir() or (PACKAGE / f"{alias.name}.py").exists()
                names.add(f"skyseg_edge.{alias.name if is_module else '__init__'}")
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
    return names


SOURCES = sorted(PACKAGE.rglob("*.py"))


def test_every_part_of_the_package_has_a_row():
    assert {part_of(path) for path in SOURCES} <= set(ALLOWED)


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_imports_follow_the_layers(path):
    part = part_of(path)
    forbidden = []
    for name in sorted(imports_of(path)):
        top, _, rest = name.partition(".")
        if top == "skyseg_edge" and rest:
            other = rest.split(".")[0]
            if other not in (part, "__init__") and other not in ALLOWED[part]:
                forbidden.append(name)
        elif top in CONFINED and CONFINED[top] != part:
            forbidden.append(name)
        elif top in ("bench", "tests"):
            forbidden.append(name)
    assert not forbidden, f"{path.relative_to(PACKAGE)} ({part}) may not import {forbidden}"


def test_the_rules_catch_a_forbidden_arrow(tmp_path):
    """The walk sees imports inside functions too: the kind that hid the old cycle through cli."""
    source = tmp_path / "runner.py"
    source.write_text("def f():\n    from skyseg_edge.cli import build_parser\n    import zenoh\n"
                      "    from skyseg_edge import evaluation\n")
    assert {"skyseg_edge.cli", "zenoh", "skyseg_edge.evaluation"} <= imports_of(source)


def test_the_data_code_imports_numpy_opencv_and_the_standard_library_only():
    import sys

    third_party = {name.split(".")[0] for path in (PACKAGE / "data").rglob("*.py") for name in imports_of(path)}
    third_party -= set(sys.stdlib_module_names) | {"skyseg_edge"}
    assert third_party <= {"numpy", "cv2"}, third_party
