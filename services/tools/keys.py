"""``rca keys``: the key table for a vehicle (``--markdown`` gives the docs' table)."""

from __future__ import annotations

import argparse

from shared.keys import TOPICS, Keys


def _rate(rate_hz: float | None) -> str:
    if rate_hz is None:
        return "on demand"
    return f"{rate_hz:g} Hz" if rate_hz >= 1 else f"{rate_hz:.2f} Hz"


def markdown_table(vehicle: str = "<v>") -> str:
    prefix = f"rca/{vehicle}"
    rows = ["| key | message | rate | producer | consumers |", "|---|---|---|---|---|"]
    for t in TOPICS:
        msg = t.model.__name__ if t.model else "(liveliness token)"
        if t.request is not None:
            msg = f"{t.request.__name__} → {msg}"
        rows.append(f"| `{prefix}/{t.name}` | {msg} | {_rate(t.rate_hz)} | {t.producer} | "
                    f"{', '.join(t.consumers)} |")
    return "\n".join(rows)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--vehicle", default="wheelchair")
    parser.add_argument("--markdown", action="store_true", help="as a Markdown table")


def run(args: argparse.Namespace) -> int:
    if args.markdown:
        print(markdown_table())
        return 0
    keys = Keys(args.vehicle)
    for t in TOPICS:
        msg = t.model.__name__ if t.model else "-"
        print(f"{keys.prefix}/{t.name:<24} {t.kind:<10} {msg:<14} {_rate(t.rate_hz):<10} {t.doc}")
    return 0
