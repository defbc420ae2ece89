"""``rca keys``: the key table for a vehicle (``--markdown`` gives the docs' table)."""

from __future__ import annotations

import argparse

from shared.keys import OWN, TOPICS, Keys, Topic, askers, matches, writers
from shared.manifest import inputs, services


def _rate(rate_hz: float | None) -> str:
    if rate_hz is None:
        return "on demand"
    return f"{rate_hz:g} Hz" if rate_hz >= 1 else f"{rate_hz:.2f} Hz"


def producers(t: Topic) -> str:
    """Who puts the key (or answers it): its writers, the identities the router lets."""
    who = writers(t)
    return "every service" if who == (OWN,) else " or ".join(who)


def consumers(t: Topic) -> str:
    """Who reads it: the services whose manifest or core reads it (the recorder's
    ``**``: every published key), the identities that may ask a queryable, and the
    tools the table names."""
    readers = [s.name for s in services() if t.kind == "pub"
               and any(matches(p, t.name) or matches(t.name, p) for p in inputs(s))]
    return ", ".join(dict.fromkeys(readers + list(askers(t)) + list(t.tools)))


def markdown_table(vehicle: str = "<v>") -> str:
    prefix = f"rca/{vehicle}"
    rows = ["| key | message | rate | producer | consumers |", "|---|---|---|---|---|"]
    for t in TOPICS:
        msg = t.model.__name__ if t.model else "(liveliness token)"
        if t.request is not None:
            msg = f"{t.request.__name__} → {msg}"
        rows.append(f"| `{prefix}/{t.name}` | {msg} | {_rate(t.rate_hz)} | {producers(t)} | "
                    f"{consumers(t)} |")
    return "\n".join(rows)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--vehicle", default="wheelchair")
    parser.add_argument("--markdown", action="store_true", help="as a Markdown table")


def run(args: argparse.Namespace) -> int:
    if args.markdown:
        print(markdown_table())
        return 0
    try:
        keys = Keys(args.vehicle)
    except ValueError as exc:
        print(f"rca keys: {exc}")
        return 2
    for t in TOPICS:
        msg = t.model.__name__ if t.model else "-"
        print(f"{keys.prefix}/{t.name:<24} {t.kind:<10} {msg:<14} {_rate(t.rate_hz):<10} {t.doc}")
    return 0
