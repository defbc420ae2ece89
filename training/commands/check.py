"""``rca record check SESSION...``: each session's checks (``training/checks.py``) as a table,
and an exit code: 0 when every session passes, 1 when one fails a check, 2 when one cannot
be read.  ``rca train all`` runs the same checks first (``--skip-checks`` trains anyway)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("sessions", nargs="+", help="recorded MCAP sessions")
    parser.add_argument("--profile", default="paper",
                        help="the training profile whose dataset settings judge it (paper, quick)")
    parser.add_argument("--config", help="the vehicle config ([rates] imu_hz); default: "
                        "$RCA_CONFIG, else config/wheelchair.toml where it exists")


def run(args: argparse.Namespace) -> int:
    from shared.config import ConfigError, load_config
    from training.sessions import DatasetError
    from training.settings import profile

    try:
        cfg = load_config(args.config)
        settings = profile(args.profile).dataset
    except (ConfigError, ValueError) as exc:
        print(f"rca record check: {exc}", file=sys.stderr)
        return 2
    failed = False
    for path in args.sessions:
        try:
            report = check(path, settings, cfg.rates.imu_hz)
        except DatasetError as exc:
            print(f"rca record check: {exc}", file=sys.stderr)
            return 2
        print(report.table())
        failed |= not report.passed
    return 1 if failed else 0


def check(path: str | Path, settings, imu_hz: float, cache: Path | None = None):
    """One session's report; ``cache`` (a JSON file) keeps reports by the session's sha256
    and the settings, so a training run again over the same files checks them once."""
    from dataclasses import asdict

    from training.checks import Check, Report, check_session
    from training.sessions import DatasetError, digest_of, load_session

    if not Path(path).is_file():
        raise DatasetError(f"{path}: no such session file")
    key = json.dumps([digest_of(Path(path)), asdict(settings), imu_hz], sort_keys=True)
    kept = json.loads(cache.read_text()) if cache is not None and cache.exists() else {}
    if key in kept:
        r = kept[key]
        return Report(Path(path).stem, [Check(**c) for c in r["checks"]], r["speeds"])
    report = check_session(load_session(path), settings, imu_hz)
    if cache is not None:
        kept[key] = {"checks": [asdict(c) for c in report.checks], "speeds": report.speeds}
        cache.parent.mkdir(parents=True, exist_ok=True)
        cache.write_text(json.dumps(kept, indent=1))
    return report
