"""The shipped terrain models alone: onnxruntime's graph optimisation levels, and static
int8 quantisation (``onnxruntime.quantization``) with what it does to the costs.

Latency is one serving call (10 patches, what the service sends per frame).  The int8
model is calibrated on camera views of the first session of a built dataset and judged
on those of the others: the mean absolute change of the cost against the float model,
and Spearman's rho of the mean cost per region against the region's measured roughness
(rms vertical acceleration), float and int8 side by side.

Then each model on each execution provider this onnxruntime has among ``--providers``
(the CPU here; a GPU's beside it on a machine with ``onnxruntime-gpu``), as the service
opens it (``shared.inference.open_session``).

    python -m bench.model [--dataset models/work/dataset] [--threads 2]
                          [--providers CUDAExecutionProvider CPUExecutionProvider]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from services.terrain import contract
from services.terrain.config import TerrainSettings
from shared.inference import CPU, check_providers, open_session, session_options

BATCH = 10
LEVELS = ("ORT_DISABLE_ALL", "ORT_ENABLE_BASIC", "ORT_ENABLE_EXTENDED", "ORT_ENABLE_ALL")


def session(path: str, threads: int, level: str = "ORT_ENABLE_ALL", spinning: bool = False):
    """The service's session (``session_options``) at another optimisation level or
    with onnxruntime's spinning threads."""
    import onnxruntime as ort

    opts = session_options(threads, spinning)
    opts.graph_optimization_level = getattr(ort.GraphOptimizationLevel, level)
    return ort.InferenceSession(path, opts, providers=["CPUExecutionProvider"])


def between_frames(sess, x: np.ndarray, runs: int = 100, work_s: float = 0.02):
    """Calls as the service makes them, each followed by ``work_s`` of the caller's own work
    (the simulator and planner of the lock-step loop, the rest of a vehicle's computer): the
    call's p50 in ms, and the process's CPU ms per call and work, all threads counted."""
    name = sess.get_inputs()[0].name
    t, cpu0 = [], time.process_time()
    for _ in range(runs):
        t0 = time.perf_counter()
        sess.run(None, {name: x})
        t.append(time.perf_counter() - t0)
        end = time.perf_counter() + work_s
        while time.perf_counter() < end:
            pass
    return float(np.percentile(t, 50) * 1e3), (time.process_time() - cpu0) / runs * 1e3


def latency(sess, x: np.ndarray, runs: int = 300) -> tuple[float, float]:
    name = sess.get_inputs()[0].name
    for _ in range(20):
        sess.run(None, {name: x})
    t = []
    for _ in range(runs):
        t0 = time.perf_counter()
        sess.run(None, {name: x})
        t.append(time.perf_counter() - t0)
    return float(np.percentile(t, 50) * 1e3), float(np.percentile(t, 99) * 1e3)


def load_views(dataset: Path, model: contract.TerrainModel):
    """Camera-view patches of the dataset as the model's input, with their session, region
    and roughness."""
    import csv

    with open(dataset / "samples.csv") as f:
        rows = list(csv.DictReader(f))
    patches = np.load(dataset / "patches.npy", mmap_mode="r")
    keep = [i for i, r in enumerate(rows) if r["view"] == "camera"]
    x = np.asarray(patches[keep], np.float32) * (1.0 / 255.0)
    if x.shape[1] != model.input_size:
        raise SystemExit(f"{dataset}: patches are {x.shape[1]} px, the model takes "
                         f"{model.input_size}")
    x = ((x - model.mean) / model.std).transpose(0, 3, 1, 2).astype(np.float32)
    pick = lambda col: np.array([rows[i][col] for i in keep])  # noqa: E731
    return x, pick("session"), pick("region"), pick("rms_accel_z").astype(float)


def costs(sess, x: np.ndarray) -> np.ndarray:
    """An rca model's costs of many patches, in [0, 1]."""
    return np.clip(np.concatenate([sess.run(["cost"], {"patches": x[i:i + 256]})[0][:, 0]
                                   for i in range(0, len(x), 256)]), 0, 1)


def region_rho(cost: np.ndarray, region: np.ndarray, rough: np.ndarray) -> float:
    from scipy.stats import spearmanr

    names = sorted({r for r in region if r})
    per = [(cost[region == r].mean(), rough[region == r].mean()) for r in names]
    return float(spearmanr([p for p, _ in per], [a for _, a in per])[0])


def quantize(path: str, calibration: np.ndarray, out: Path) -> Path:
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    class Reader(CalibrationDataReader):
        def __init__(self):
            self.batches = iter([{"patches": calibration[i:i + 32]}
                                 for i in range(0, len(calibration), 32)])

        def get_next(self):
            return next(self.batches, None)

    pre = out.with_suffix(".pre.onnx")
    quant_pre_process(path, str(pre))
    quantize_static(str(pre), str(out), Reader(), quant_format=QuantFormat.QDQ,
                    per_channel=True)
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", default="models/work/dataset",
                        help="a built dataset (rca dataset build) for calibration and accuracy")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--providers", nargs="+", type=provider,
                        default=["CUDAExecutionProvider", "CPUExecutionProvider"])
    args = parser.parse_args()
    dataset = Path(args.dataset)
    tmp = Path(tempfile.mkdtemp(prefix="bench-model-"))
    print(f"bench/model: one call of {BATCH} patches, onnxruntime threads {args.threads}")
    for kind, path in TerrainSettings().models.items():
        model = contract.load(path, args.threads)
        x = np.random.default_rng(0).standard_normal(
            (BATCH, 3, model.input_size, model.input_size)).astype(np.float32)
        for level in LEVELS:
            p50, p99 = latency(session(path, args.threads, level), x)
            print(f"  {path} {level:<20} p50 {p50:.3f} ms p99 {p99:.3f} ms")
        (on_p50, on_cpu), (off_p50, off_cpu) = (
            between_frames(session(path, args.threads, spinning=spin), x) for spin in (True, False))
        print(f"  {path} between frames (20 ms of other work after each call): spinning "
              f"(onnxruntime's default) p50 {on_p50:.3f} ms, CPU {on_cpu:.1f} ms per cycle; "
              f"sleeping (the service) p50 {off_p50:.3f} ms, CPU {off_cpu:.1f} ms: "
              f"{on_cpu / off_cpu:.2f}x the CPU spinning")
        if kind != "rca":
            continue
        if not (dataset / "patches.npy").is_file():
            print(f"  int8: no dataset at {dataset} (rca dataset build): skipped")
            continue
        views, sessions, region, rough = load_views(dataset, model)
        first = sessions == sessions[0]
        calib, test = views[first][::4][:512], ~first
        q = quantize(path, calib, tmp / "rca.int8.onnx")
        qsess, fsess = session(str(q), args.threads), session(path, args.threads)
        p50, p99 = latency(qsess, x)
        print(f"  {path} int8 static (QDQ, per channel) p50 {p50:.3f} ms p99 {p99:.3f} ms, "
              f"{q.stat().st_size} bytes")
        f_cost, q_cost = costs(fsess, views[test]), costs(qsess, views[test])
        print(f"  int8 against float on {int(test.sum())} held-out camera views: cost MAE "
              f"{np.mean(np.abs(q_cost - f_cost)):.4f}, max {np.max(np.abs(q_cost - f_cost)):.4f}; "
              f"region Spearman float {region_rho(f_cost, region[test], rough[test]):.3f}, "
              f"int8 {region_rho(q_cost, region[test], rough[test]):.3f}")
    by_provider(args.providers, args.threads)
    return 0


def provider(name: str) -> str:
    try:
        return check_providers([name])[0]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def by_provider(providers: list[str], threads: int) -> None:
    """Each shipped model's serving call on each of ``providers`` this onnxruntime has, and
    the ratio against the CPU's in the same run."""
    import onnxruntime as ort

    have = ort.get_available_providers()
    print("  by execution provider (one serving call):")
    for name in providers:
        if name not in have:
            print(f"    {name}: not in this onnxruntime (it has {', '.join(have)})")
    usable = [p for p in providers if p in have]
    for path in TerrainSettings().models.values():
        size = contract.load(path, threads).input_size
        x = np.random.default_rng(0).standard_normal((BATCH, 3, size, size)).astype(np.float32)
        timed = {}
        for name in usable:
            sess = open_session(path, threads, [name], f"model {Path(path).name}")
            timed[name] = (sess.get_providers()[0], *latency(sess, x))
        for name, (taken, p50, p99) in timed.items():
            ratio = f", {timed[CPU][1] / p50:.2f}x the CPU's speed" if CPU in timed else ""
            print(f"    {path} {name} (runs on {taken}): p50 {p50:.3f} ms p99 {p99:.3f} ms"
                  + ratio)

if __name__ == "__main__":
    sys.exit(main())
