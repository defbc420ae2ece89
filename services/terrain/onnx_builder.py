"""Small real ONNX models under the contract, for tests and benchmarks that must not depend
on a training run.  Needs the ``onnx`` package (the ``dev`` extra).

``cnn_model`` is a 3-layer CNN of random weights at the size we expect training
to ship; ``brightness_model`` costs a patch by its mean brightness (so a test
can predict what it says); ``semantic_model`` classifies by brightness too.
"""

from __future__ import annotations

import json

import numpy as np

NORM = {"mean": [0.5, 0.5, 0.5], "std": [0.25, 0.25, 0.25]}


def _metadata(kind: str, size: int, patch: int = 256, **extra) -> dict[str, str]:
    meta = {"rca.contract": "1", "rca.kind": kind, "rca.patch_size": str(patch),
            "rca.input_size": str(size), "rca.normalization": json.dumps(NORM),
            "rca.outputs": json.dumps({"cost": "traversal cost in [0, 1]"} if kind == "rca"
                                      else {"logits": "class scores"}),
            "rca.data_digest": "none", "rca.metrics": "{}", "rca.commit": "test"}
    meta.update({k: (v if isinstance(v, str) else json.dumps(v)) for k, v in extra.items()})
    return meta


def _save(graph, meta: dict[str, str], path) -> str:
    import onnx
    from onnx import helper
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    for k, v in meta.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = k, v
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return str(path)


def _io(size: int, outputs: dict[str, int]):
    from onnx import TensorProto, helper
    inp = helper.make_tensor_value_info("patches", TensorProto.FLOAT, ["N", 3, size, size])
    outs = [helper.make_tensor_value_info(n, TensorProto.FLOAT, ["N", d]) for n, d in
            outputs.items()]
    return inp, outs


def brightness_model(path, size: int = 16, gain: float = -4.0, meta: dict | None = None,
                     confidence: float | None = None) -> str:
    """cost = sigmoid(gain * mean normalised brightness): dark patches cost more (gain < 0).
    With ``confidence``: a ``confidence`` output, ``confidence`` x sigmoid(4 x brightness)
    (bright patches are the familiar ones; a ``confidence`` above 2 breaks the contract)."""
    from onnx import helper, numpy_helper
    inp, outs = _io(size, {"cost": 1, **({"confidence": 1} if confidence is not None else {})})
    inits = [numpy_helper.from_array(np.full((3, 1), gain / 3, np.float32), "w")]
    nodes = [helper.make_node("GlobalAveragePool", ["patches"], ["gap"]),
             helper.make_node("Flatten", ["gap"], ["flat"]),
             helper.make_node("MatMul", ["flat", "w"], ["logit"]),
             helper.make_node("Sigmoid", ["logit"], ["cost"])]
    if confidence is not None:
        inits += [numpy_helper.from_array(np.full((3, 1), 4.0 / 3, np.float32), "wc"),
                  numpy_helper.from_array(np.array(confidence, np.float32), "scale")]
        nodes += [helper.make_node("MatMul", ["flat", "wc"], ["clogit"]),
                  helper.make_node("Sigmoid", ["clogit"], ["csig"]),
                  helper.make_node("Mul", ["csig", "scale"], ["confidence"])]
    graph = helper.make_graph(nodes, "brightness", [inp], outs, inits)
    return _save(graph, {**_metadata("rca", size), **(meta or {})}, path)


def semantic_model(path, size: int = 16, classes=("asphalt", "gravel"),
                   costs=None) -> str:
    """logits = [-brightness, +brightness]: bright patches are the second class."""
    from onnx import helper, numpy_helper
    inp, outs = _io(size, {"logits": len(classes)})
    w = np.zeros((3, len(classes)), np.float32)
    w[:, 0], w[:, -1] = -1.0, 1.0
    nodes = [helper.make_node("GlobalAveragePool", ["patches"], ["gap"]),
             helper.make_node("Flatten", ["gap"], ["flat"]),
             helper.make_node("MatMul", ["flat", "w"], ["logits"])]
    graph = helper.make_graph(nodes, "semantic", [inp], outs, [numpy_helper.from_array(w, "w")])
    costs = costs or {c: i / max(1, len(classes) - 1) for i, c in enumerate(classes)}
    return _save(graph, _metadata("semantic", size, **{"rca.classes": list(classes),
                                                       "rca.class_costs": costs}), path)


def cnn_model(path, size: int = 64, widths=(16, 32, 64), seed: int = 0) -> str:
    """Conv-ReLU x3 (stride 2) -> global pool -> cost (sigmoid) and spectrum (387) heads."""
    from onnx import helper, numpy_helper
    rng = np.random.default_rng(seed)
    inp, outs = _io(size, {"cost": 1, "spectrum": 387})
    inits, nodes, prev, cin = [], [], "patches", 3
    for i, cout in enumerate(widths):
        w = rng.normal(0, np.sqrt(2 / (cin * 9)), (cout, cin, 3, 3)).astype(np.float32)
        inits += [numpy_helper.from_array(w, f"w{i}"),
                  numpy_helper.from_array(np.zeros(cout, np.float32), f"b{i}")]
        nodes += [helper.make_node("Conv", [prev, f"w{i}", f"b{i}"], [f"c{i}"], strides=[2, 2],
                                   pads=[1, 1, 1, 1]),
                  helper.make_node("Relu", [f"c{i}"], [f"r{i}"])]
        prev, cin = f"r{i}", cout
    head_c = rng.normal(0, 0.1, (cin, 1)).astype(np.float32)
    head_s = rng.normal(0, 0.1, (cin, 387)).astype(np.float32)
    inits += [numpy_helper.from_array(head_c, "hc"), numpy_helper.from_array(head_s, "hs")]
    nodes += [helper.make_node("GlobalAveragePool", [prev], ["gap"]),
              helper.make_node("Flatten", ["gap"], ["feat"]),
              helper.make_node("MatMul", ["feat", "hc"], ["logit"]),
              helper.make_node("Sigmoid", ["logit"], ["cost"]),
              helper.make_node("MatMul", ["feat", "hs"], ["spectrum"])]
    graph = helper.make_graph(nodes, "rca_cnn", [inp], outs, inits)
    return _save(graph, _metadata("rca", size), path)
