"""Inboxes and dispatcher threads: how samples get from Zenoh's callbacks to the handlers.

A Zenoh callback only appends a sample to its inbox (constant time, never blocking); a
dispatcher thread takes them in arrival order, decodes and hands them on, the newest N
where an inbox keeps only N.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable
from typing import Any


class Inbox:
    """One subscription's or queryable's pending samples inside the dispatcher queue.

    Bounded twice, whatever ``keep`` says: at most ``max_messages`` and ``max_bytes``
    waiting (the oldest dropped and counted), so a flood on one key cannot exhaust the
    service.  ``prepare(sample)`` decodes and checks a sample (``None``: refused, and
    counted by it); ``process(prepared)`` hands it on.  With ``keep=N`` only the newest N
    samples that ``prepare`` accepts are processed: junk cannot push real messages out.
    """

    __slots__ = ("name", "keep", "pending", "bytes", "max_messages", "max_bytes", "prepare",
                 "process")

    def __init__(self, name: str, keep: int | None, process: Callable[[Any], None],
                 prepare: Callable[[Any], Any] | None = None, max_messages: int = 1000,
                 max_bytes: int = 1 << 26):
        if keep is not None and keep < 1:
            raise ValueError("keep must be None (keep all) or at least 1")
        self.name, self.keep, self.process = name, keep, process
        self.prepare = prepare or (lambda item: item)
        self.max_messages, self.max_bytes = max_messages, max_bytes
        self.pending: deque[list] = deque()
        self.bytes = 0


class Dispatcher:
    """A worker thread of the bus: samples in arrival order, newest-N per inbox where asked.

    Each bus has one for its data and one for its urgent keys (the estop), so that
    nothing queued on the data keys can delay a safety message.  ``on_drop(key)`` is told
    of each sample dropped from a full or keep=N inbox (the bus counts it).
    """

    def __init__(self, thread_name: str, on_drop: Callable[[str], None]):
        self._on_drop = on_drop
        self._cond = threading.Condition()
        self._queue: deque[list] = deque()
        self._inboxes: list[Inbox] = []
        self._stopping = False
        self.thread = threading.Thread(target=self._run, name=thread_name, daemon=True)
        self.thread.start()

    def add(self, inbox: Inbox) -> Inbox:
        with self._cond:
            self._inboxes.append(inbox)
        return inbox

    def put(self, inbox: Inbox, item: Any, size: int = 0) -> None:
        """Called from Zenoh callbacks: constant time, never blocks on work."""
        entry = [inbox, item, size, False]   # inbox, sample (None: dropped), bytes, prepared
        with self._cond:
            pending = inbox.pending
            while pending and (len(pending) >= inbox.max_messages or
                               inbox.bytes + size > inbox.max_bytes):
                old = pending.popleft()
                inbox.bytes -= old[2]
                old[1] = None           # dropped: its slot in the queue is skipped
                self._on_drop(inbox.name)
            pending.append(entry)
            inbox.bytes += size
            self._queue.append(entry)
            self._cond.notify()

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._queue and not self._stopping:
                    self._cond.wait()
                if self._stopping:
                    return
                batch, self._queue = self._queue, deque()
                newest: list[tuple[Inbox, list[list]]] = []
                for inbox in self._inboxes:
                    if inbox.keep is not None and inbox.pending:
                        newest.append((inbox, list(inbox.pending)))
                    inbox.pending.clear()
                    inbox.bytes = 0
            for inbox, entries in newest:      # keep=N: the newest N that decode
                kept, keep = 0, inbox.keep or 0
                for entry in reversed(entries):
                    if entry[1] is None:
                        continue
                    if kept < keep:
                        entry[1], entry[3] = inbox.prepare(entry[1]), True
                        kept += entry[1] is not None
                    else:
                        entry[1] = None
                        self._on_drop(inbox.name)
            for inbox, item, _size, prepared in batch:
                if item is not None and not prepared:
                    item = inbox.prepare(item)
                if item is not None:
                    inbox.process(item)

    def waiting(self, name: str) -> int:
        """Samples waiting in this dispatcher's inboxes named ``name``."""
        with self._cond:
            return sum(len(i.pending) for i in self._inboxes if i.name == name)

    def stop(self) -> None:
        with self._cond:
            self._stopping = True
            self._cond.notify()
        if threading.current_thread() is not self.thread:
            self.thread.join(timeout=2.0)
