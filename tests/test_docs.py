"""The docs say what the code does, at least where it is cheap to check: every module a doc
names (``services/stack/watch.py``, ``services.stack.watch.wheel_share``) is there."""

from __future__ import annotations

import importlib
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = "services|shared|learning|training|evaluation|fixtures|bench|scripts|tests"
FILE = re.compile(rf"`((?:{PACKAGES})/[\w/.-]+\.py)(?:::\w+)?`")
DOTTED = re.compile(r"`((?:services|shared|learning|training|evaluation)(?:\.\w+)+)`")


def named(dotted: str) -> bool:
    """Whether ``a.b.c`` is a module, or an attribute of the longest module it starts with."""
    parts = dotted.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        for attr in parts[i:]:
            if not hasattr(obj, attr):
                return False
            obj = getattr(obj, attr)
        return True
    return False


def test_every_file_and_module_the_docs_name_exists():
    missing = []
    for doc in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        text = doc.read_text()
        missing += [f"{doc.name}: {p}" for p in FILE.findall(text)
                    if not (ROOT / p).exists() and not re.search(r"/[A-Z]+\.py$", p)]
        missing += [f"{doc.name}: {d}" for d in DOTTED.findall(text) if not named(d)]
    assert not missing, "\n".join(missing)


def test_the_check_sees_a_stale_name():
    assert named("services.stack.watch.wheel_share")
    assert not named("services.sim.core.wheel_share")         # where it was before
    assert FILE.findall("in `services/sim/core.py::SimCore`.") == ["services/sim/core.py"]
