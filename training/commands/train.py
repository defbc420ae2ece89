"""``rca train``: the RCA method from recorded sessions to ONNX models.

    rca train all SESSIONS... -o models/ [--profile paper|quick] [--device auto] [--skip-checks]
    rca train clusters|costs|model|semantic|semantic_comfort --data DATASET --work WORK
    rca train export --data DATASET --work WORK -o models/

``all`` first runs ``rca record check`` on each session and stops on one that fails.
Any of them runs on several processes, GPUs or machines under ``torchrun``
(DistributedDataParallel, ``training/distributed.py``):

    torchrun --standalone --nproc-per-node 2 -m services.cli train all SESSIONS -o models/
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

STEPS = ("clusters", "costs", "model", "semantic", "semantic_comfort")


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--profile", default="paper", help="paper (the paper's settings) or quick")
    p.add_argument("--device", default="auto", help="auto, cpu or cuda[:N]")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--holdout", default="", help="session held out for the metrics "
                   "(default: the last one)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="step", required=True, metavar="STEP")
    p = sub.add_parser("all", help="dataset, clusters, costs, model, semantic, semantic_comfort, export, report")
    p.add_argument("sessions", nargs="+", help="recorded MCAP sessions")
    p.add_argument("-o", "--out", required=True, help="where the models and report go")
    p.add_argument("--work", help="checkpoints and the dataset (default: OUT/work)")
    p.add_argument("--skip-checks", action="store_true",
                   help="train even on a session that fails rca record check")
    p.add_argument("--config", help="the vehicle config the checks read ([rates] imu_hz)")
    _common(p)
    for step in STEPS:
        p = sub.add_parser(step, help=f"run the {step} step on a built dataset")
        p.add_argument("--data", required=True, help="dataset folder (rca dataset build)")
        p.add_argument("--work", required=True, help="checkpoints of the steps")
        _common(p)
    p = sub.add_parser("export", help="the trained networks to contract ONNX files")
    p.add_argument("--data", required=True, help="the dataset they were trained on")
    p.add_argument("--work", required=True, help="the training work folder")
    p.add_argument("-o", "--out", required=True, help="folder for the ONNX models")
    _common(p)


def settings_of(args):
    from training.settings import profile, replace
    return replace(profile(args.profile), seed=args.seed, holdout=args.holdout)


def run(args: argparse.Namespace) -> int:
    import logging

    from training import dataset as datasets
    from training.distributed import barrier, finish, world
    from training.export import ExportError
    from training.pipeline import Pipeline, _finite
    from training.sessions import DatasetError

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        s = settings_of(args)
        main = world().main
        if args.step == "all":
            work = Path(args.work or Path(args.out) / "work")
            if main:                       # one process builds the dataset, all load it
                if not _checked(args, s.dataset, work):
                    return 2
                _dataset(args.sessions, work / "dataset", s.dataset, not args.no_progress)
            barrier()
            ds = _dataset(args.sessions, work / "dataset", s.dataset, False)
            pipe = Pipeline(ds, work, s, args.device, not args.no_progress)
            summary = pipe.all(args.out)
            if main:
                print(f"wrote {', '.join(f'{args.out}/{n}.onnx' for n in summary['export'])} "
                      f"and {args.out}/report.md in {summary['seconds']} s")
            return 0
        pipe = Pipeline(datasets.load(args.data), args.work, s, args.device,
                        not args.no_progress)
        if args.step == "export":
            for name, r in pipe.export(args.out).items():
                print(f"{args.out}/{name}.onnx: {r['bytes']} bytes, parity {r['max_abs_diff']}")
            return 0
        result = getattr(pipe, args.step)()
        if main:
            print(json.dumps(_finite(result["metrics"]), indent=1, default=float))
        return 0
    except (DatasetError, ExportError, ValueError) as exc:
        print(f"rca train: {exc}", file=sys.stderr)
        return 2
    finally:
        finish()


def _checked(args, settings, work: Path) -> bool:
    """``rca record check`` on each session (kept in ``work/checks.json``): False, with the
    failing sessions' tables, when one fails and ``--skip-checks`` was not given."""
    from shared.config import load_config
    from training.commands.check import check

    imu_hz = load_config(args.config).rates.imu_hz
    failing = []
    for path in args.sessions:
        report = check(path, settings, imu_hz, work / "checks.json")
        if not report.passed:
            print(report.table(), file=sys.stderr)
            failing.append(f"{report.session} ({', '.join(report.failed)})")
    if failing and not args.skip_checks:
        print(f"rca train: {'; '.join(failing)} fails rca record check: record again, or "
              f"--skip-checks to train on it anyway", file=sys.stderr)
        return False
    if failing:
        print(f"rca train: training on {'; '.join(failing)} anyway (--skip-checks)",
              file=sys.stderr)
    return True


def _dataset(sessions, root: Path, settings, progress: bool):
    """The dataset of ``sessions``, rebuilt unless ``root`` holds it for the same files and
    settings."""
    from dataclasses import asdict

    from training import dataset as datasets
    from training.sessions import DatasetError

    try:
        ds = datasets.load(root)
        same = ([s["path"] for s in ds.info["sessions"]] == [str(Path(p)) for p in sessions]
                and ds.info["settings"] == asdict(settings))
        if same:
            return ds
    except DatasetError:
        pass
    return datasets.build(list(sessions), root, settings, progress)
