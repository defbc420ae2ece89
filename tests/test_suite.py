"""The suite's own bookkeeping."""

from pathlib import Path

from tests.conftest import LONGEST_FIRST

ROOT = Path(__file__).parents[1]


def test_the_longest_files_scheduled_first_exist():
    """A renamed file would silently drop to its collection place (the lane's end)."""
    assert [p for p in LONGEST_FIRST if not (ROOT / p).is_file()] == []
