"""``rca train export``: trained networks to ONNX files under the terrain model contract
(docs/model-contract.md), with a parity check of onnxruntime against torch."""

from __future__ import annotations

import json
import subprocess
import warnings
from pathlib import Path

import numpy as np
import torch

PARITY_TOL = 1e-4


class ExportError(RuntimeError):
    pass


def commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], capture_output=True,
                             text=True, timeout=5, cwd=Path(__file__).parent)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5,
                               cwd=Path(__file__).parent).stdout.strip()
        return (out.stdout.strip() or "unknown") + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def export(module: torch.nn.Module, path: str | Path, outputs: list[str], input_size: int,
           metadata: dict[str, str], probe: torch.Tensor, input_name: str = "patches") -> dict:
    """Write ``module`` to ``path`` (atomically, after the parity check passes) and return
    the parity numbers: max |onnxruntime - torch| over ``probe``.  The input is N x 3 x
    ``input_size`` x ``input_size`` patches, or (``input_name`` other than ``patches``) rows
    shaped like ``probe``'s."""
    import onnx
    import onnxruntime as ort

    path = Path(path)
    tmp = path.with_suffix(".tmp.onnx")
    module = module.cpu().eval()
    dummy = torch.zeros(2, 3, input_size, input_size) if input_name == "patches" else \
        torch.zeros(2, *probe.shape[1:])
    with warnings.catch_warnings():     # the legacy exporter warns that it is legacy
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(module, (dummy,), str(tmp), input_names=[input_name],
                          output_names=outputs, opset_version=17, dynamo=False,
                          dynamic_axes={input_name: {0: "N"}, **{o: {0: "N"} for o in outputs}})
    model = onnx.load(str(tmp))
    for k, v in metadata.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = k, v
    onnx.checker.check_model(model)
    onnx.save(model, str(tmp))
    sess = ort.InferenceSession(str(tmp), providers=["CPUExecutionProvider"])
    got = sess.run(outputs, {input_name: probe.numpy()})
    with torch.no_grad():
        want = module(probe)
    want = want if isinstance(want, tuple) else (want,)
    diffs = {name: float(np.max(np.abs(g - w.numpy()))) for name, g, w in zip(outputs, got, want)}
    if max(diffs.values()) > PARITY_TOL:
        tmp.unlink()
        raise ExportError(f"{path}: onnxruntime differs from torch by {diffs} (> {PARITY_TOL})")
    tmp.replace(path)
    return {"max_abs_diff": diffs, "patches": int(len(probe))}


def contract_metadata(kind: str, patch_size: int, input_size: int, mean, std, outputs: dict,
                      digest: str, metrics: dict, config: dict, trained_at: str | None = None,
                      **extra) -> dict[str, str]:
    meta = {"rca.contract": "1", "rca.kind": kind, "rca.patch_size": str(patch_size),
            "rca.input_size": str(input_size),
            "rca.normalization": json.dumps({"mean": list(mean), "std": list(std)}),
            "rca.outputs": json.dumps(outputs), "rca.data_digest": digest,
            "rca.metrics": json.dumps(metrics), "rca.config": json.dumps(config),
            "rca.commit": trained_at or commit()}
    meta.update({k: json.dumps(v) for k, v in extra.items()})
    return meta
