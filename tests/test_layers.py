"""The packages are layers, and an import only points down: ``shared`` is the ground floor,
``learning`` (what the vehicle and training share) above it, then the ``services``, then
``training`` and ``evaluation`` at the top.  ``fixtures`` serves the tests, benchmarks and
scripts; no package imports ``tests``.  Every import is read, those inside functions too:
a lazy import is still an arrow."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: package -> the packages it may import besides itself
MAY_IMPORT = {
    "shared": set(),
    "learning": {"shared"},
    "services": {"shared", "learning"},
    "training": {"shared", "learning", "services"},
    "evaluation": {"shared", "learning", "services", "training"},
    "fixtures": {"shared", "learning", "services"},
    "bench": {"shared", "learning", "services", "training", "evaluation", "fixtures"},
    "scripts": {"shared", "learning", "services", "training", "evaluation", "fixtures"},
}


def imports(path: Path) -> list[tuple[int, str]]:
    """The first-party packages a file imports, with the line of each import."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name.split(".")[0]) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.lineno, node.module.split(".")[0]))
    return [(line, name) for line, name in found if name in MAY_IMPORT or name == "tests"]


def test_every_import_points_down_the_layers():
    wrong = []
    for package, allowed in MAY_IMPORT.items():
        for path in sorted((ROOT / package).rglob("*.py")):
            for line, name in imports(path):
                if name != package and name not in allowed:
                    wrong.append(f"{path.relative_to(ROOT)}:{line} imports {name}")
    assert not wrong, "\n".join(wrong)


def test_the_check_sees_a_lazy_import(tmp_path):
    path = tmp_path / "x.py"
    path.write_text("def f():\n    from services.sim.core import SimCore\n    import tests.stack\n")
    assert imports(path) == [(2, "services"), (3, "tests")]
