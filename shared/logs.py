"""A warning at a limited rate: the first of a kind at once, then one per period, with the
number held back."""

from __future__ import annotations

import logging
import time


class RateLimitedLog:
    """Logs the first message of each kind, then at most one per ``period_s`` with a count."""

    def __init__(self, logger: logging.Logger, period_s: float = 5.0):
        self._logger, self._period = logger, period_s
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def warning(self, kind: str, text: str) -> None:
        now = time.monotonic()
        if now - self._last.get(kind, -1e9) < self._period:
            self._suppressed[kind] = self._suppressed.get(kind, 0) + 1
            return
        more = self._suppressed.pop(kind, 0)
        self._last[kind] = now
        self._logger.warning("%s%s", text, f" ({more} more since last report)" if more else "")
