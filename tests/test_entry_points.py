"""Where programs start: every bench suite is registered, the library has no `__main__` of its own
(`python -m skyseg_edge` and the `skyseg-edge` script are its only entry points). That only they
import the command line is one of the layers in `test_layering.py`."""

from __future__ import annotations

import ast
import re
from pathlib import Path

from bench.__main__ import SUITES, parser

ROOT = Path(__file__).resolve().parent.parent
MAIN_GUARD = re.compile(r"""^if\s+__name__\s*==\s*['"]__main__['"]""", re.M)


def suite_names() -> dict[str, str]:
    """Module name -> NAME of every module in bench/ that assigns a top-level NAME."""
    names = {}
    for path in sorted((ROOT / "bench").glob("*.py")):
        for node in ast.parse(path.read_text()).body:
            if (isinstance(node, ast.Assign) and [getattr(t, "id", None) for t in node.targets] == ["NAME"]
                    and isinstance(node.value, ast.Constant)):
                names[path.stem] = node.value.value
    return names


def test_bench_help_lists_every_suite_module():
    names = suite_names()
    assert len(names) >= 13
    help_text = parser().format_help()
    choices = re.search(r"\{([^}]*)\}", help_text).group(1).split(",")
    for module, name in names.items():
        assert name in choices, f"bench/{module}.py is not a registered suite"
        assert SUITES[name].__name__ == f"bench.{module}"
    assert set(choices) == {*names.values(), "all"}


def test_no_library_module_has_a_main_guard():
    guarded = [str(path.relative_to(ROOT)) for path in (ROOT / "skyseg_edge").rglob("*.py")
               if path.name != "__main__.py" and MAIN_GUARD.search(path.read_text())]
    assert guarded == []
    assert 'skyseg-edge = "skyseg_edge.cli:main"' in (ROOT / "pyproject.toml").read_text()
