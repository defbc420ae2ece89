"""The model contract (docs/model-contract.md): load an ONNX file and check every rule."""

from __future__ import annotations

import hashlib
import json
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from shared.comfort import RIDE_FULL_SCALE
from shared.inference import open_session

CONTRACT = "1"
REQUIRED = ("rca.contract", "rca.kind", "rca.patch_size", "rca.input_size", "rca.normalization",
            "rca.outputs")


class ContractError(ValueError):
    """A model that breaks the contract; the message names the rule."""


class Head(ABC):
    """One kind of model (``rca.kind``): which outputs it must have, and how its outputs
    become costs.  A kind is a subclass registered with :func:`register_kind`; the contract
    checks ``rca.kind`` against the registered ones, so a new kind is one class (in its
    backend's file) and its test."""

    #: outputs whose test-run values must lie in [0, 1]
    bounded: tuple[str, ...] = ()

    @classmethod
    @abstractmethod
    def check(cls, path: str, outputs: dict[str, list], meta: dict[str, str],
              class_costs: dict[str, float] | None) -> Head:
        """This kind's rules on the outputs (name -> shape) and metadata; raises
        ContractError naming the broken one."""

    @abstractmethod
    def infer(self, session, patches: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """N x 3 x S x S normalised patches -> N costs in [0, 1] and, where the kind has one,
        N confidences in [0, 1] (None where not)."""


KINDS: dict[str, type[Head]] = {}


def register_kind(name: str) -> Callable[[type[Head]], type[Head]]:
    def add(cls: type[Head]) -> type[Head]:
        if KINDS.get(name, cls) is not cls:
            raise ValueError(f"model kind {name!r} is registered twice")
        KINDS[name] = cls
        return cls
    return add


@register_kind("rca")
class CostHead(Head):
    """A cost per patch (output ``cost``, N x 1), in ride units where the model carries its
    map (``rca.ride_units``); optional ``confidence`` (N x 1) and ``spectrum`` (N x 387)."""

    bounded = ("cost", "confidence")

    def __init__(self, ride: tuple[np.ndarray, np.ndarray] | None, confident: bool):
        self.ride, self.confident = ride, confident

    @classmethod
    def check(cls, path, outputs, meta, class_costs) -> CostHead:
        if "cost" not in outputs or len(outputs["cost"]) != 2 or outputs["cost"][1] != 1:
            raise ContractError(f"{path}: an rca model needs output 'cost' N x 1")
        if "spectrum" in outputs and outputs["spectrum"][1:] != [387]:
            raise ContractError(f"{path}: output 'spectrum' must be N x 387")
        if "confidence" in outputs and outputs["confidence"][1:] != [1]:
            raise ContractError(f"{path}: output 'confidence' must be N x 1")
        return cls(_ride_units(path, meta), "confidence" in outputs)

    def infer(self, session, patches):
        names = ["cost", "confidence"] if self.confident else ["cost"]
        out = session.run(names, {"patches": patches})
        cost = np.clip(out[0][:, 0], 0.0, 1.0)
        if self.ride is not None:
            cost = np.clip(np.interp(cost, *self.ride) / RIDE_FULL_SCALE, 0.0, 1.0)
        confidence = np.clip(out[1][:, 0], 0.0, 1.0).astype(np.float32) \
            if self.confident else None
        return cost.astype(np.float32), confidence


@register_kind("semantic")
class ClassHead(Head):
    """Class logits per patch (output ``logits``, N x classes), each class costing its entry
    of ``rca.class_costs`` (the service's ``class_costs`` over the model's own)."""

    def __init__(self, classes: list[str], class_costs: dict[str, float]):
        self.classes, self.class_costs = classes, class_costs
        self._table = np.array([class_costs[c] for c in classes], np.float32)

    @classmethod
    def check(cls, path, outputs, meta, class_costs) -> ClassHead:
        try:
            classes = list(json.loads(meta["rca.classes"]))
            costs = {str(k): float(v) for k, v in json.loads(meta["rca.class_costs"]).items()}
        except (KeyError, ValueError, TypeError, AttributeError) as exc:
            raise ContractError(f"{path}: a semantic model needs rca.classes and "
                                f"rca.class_costs: {exc}") from None
        costs.update(class_costs or {})
        if "logits" not in outputs or outputs["logits"][1:] != [len(classes)]:
            raise ContractError(f"{path}: a semantic model needs output 'logits' N x "
                                f"{len(classes)}")
        lacking = [c for c in classes if c not in costs]
        if lacking or not all(0.0 <= v <= 1.0 for v in costs.values()):
            raise ContractError(f"{path}: class_costs must give every class ({lacking} lack "
                                f"one) a cost in [0, 1]")
        return cls(classes, costs)

    def infer(self, session, patches):
        (logits,) = session.run(["logits"], {"patches": patches})
        return self._table[np.argmax(logits, axis=1)], None


@dataclass
class TerrainModel:
    path: str
    model_id: str
    kind: str
    patch_size: int
    input_size: int
    mean: np.ndarray
    std: np.ndarray
    metadata: dict[str, str]
    session: Any                  # onnxruntime.InferenceSession
    head: Head

    def run(self, patches: np.ndarray) -> np.ndarray:
        """N x 3 x S x S normalised patches -> N costs in [0, 1] (in ride units where the
        model carries its map: the ride measure over ``RIDE_FULL_SCALE``)."""
        return self.infer(patches)[0]

    def infer(self, patches: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Costs as :meth:`run`, and each patch's confidence in [0, 1] where the model has
        that output (None where not), from one pass."""
        return self.head.infer(self.session, patches)


def model_in(folder: str | Path, name: str) -> str:
    """The file a model's ``name`` means under the models ``folder``: a name as a request
    from the network carries it (``rca.onnx``, ``adapted/rca-1a2b.onnx``), never a path out
    of the folder; raises ContractError otherwise."""
    parts = Path(name).parts
    if not name or Path(name).is_absolute() or "\\" in name or \
            any(p in ("..", ".") or p.startswith(".") for p in parts):
        raise ContractError(f"{name!r}: a model is named by its file under the models folder "
                            f"({folder}), not by a path")
    if not name.endswith(".onnx"):
        raise ContractError(f"{name!r}: a model file ends in .onnx")
    root = Path(folder).resolve()
    path = (root / name).resolve()
    if not path.is_relative_to(root):
        raise ContractError(f"{name!r} leads out of the models folder ({folder})")
    if not path.is_file():
        raise ContractError(f"{name!r}: no such model in {folder}")
    return str(path)


def load(path: str, threads: int = 2, class_costs: dict[str, float] | None = None,
         batch: int = 10, providers: list[str] | tuple[str, ...] = ("CPUExecutionProvider",)
         ) -> TerrainModel:
    """Open, check, test-run and warm up a model on the first of ``providers`` onnxruntime
    has (``shared.inference.open_session``); raises ContractError naming what is wrong.

    The rules, in order: the file opens in onnxruntime (:func:`_open`); the metadata
    (:func:`_check_metadata`); the input (:func:`_check_input`); the outputs of its kind
    (its :class:`Head`'s ``check``); a test run on zeros (:func:`_check_test_run`).
    """
    p = Path(path)
    if not p.is_file():
        raise ContractError(f"{path}: no such model file")
    data = p.read_bytes()
    session = _open(path, data, threads, providers)
    meta = dict(session.get_modelmeta().custom_metadata_map)
    kind, patch, size, mean, std = _check_metadata(path, meta)
    _check_input(path, session, size)
    outputs = {o.name: o.shape for o in session.get_outputs()}
    head = KINDS[kind].check(path, outputs, meta, class_costs)
    model = TerrainModel(path=str(p), model_id=f"{p.name}@{hashlib.sha256(data).hexdigest()[:12]}",
                         kind=kind, patch_size=patch, input_size=size, mean=mean, std=std,
                         metadata=meta, session=session, head=head)
    _check_test_run(path, session, head, size)
    model.infer(np.zeros((batch, 3, size, size), np.float32))   # warm up at the serving batch
    return model


def _open(path: str, data: bytes, threads: int, providers):
    try:
        return open_session(data, threads, providers, f"model {Path(path).name}")
    except Exception as exc:
        raise ContractError(f"{path}: not a model onnxruntime can open: {exc}") from None


def _check_metadata(path: str, meta: dict[str, str]):
    """The required keys, the contract version, the kind and the sizes: (kind, patch_size,
    input_size, mean, std)."""
    missing = [k for k in REQUIRED if k not in meta]
    if missing:
        raise ContractError(f"{path}: metadata lacks {', '.join(missing)}")
    if meta["rca.contract"] != CONTRACT:
        raise ContractError(f"{path}: contract version {meta['rca.contract']!r}, "
                            f"this service serves {CONTRACT!r}")
    kind = meta["rca.kind"]
    if kind not in KINDS:
        raise ContractError(f"{path}: rca.kind must be one of {', '.join(KINDS)}, not {kind!r}")
    try:
        patch, size = int(meta["rca.patch_size"]), int(meta["rca.input_size"])
        norm = json.loads(meta["rca.normalization"])
        mean = np.array(norm["mean"], np.float32).reshape(3)
        std = np.array(norm["std"], np.float32).reshape(3)
        json.loads(meta["rca.outputs"])
    except (ValueError, KeyError, TypeError) as exc:
        raise ContractError(f"{path}: bad metadata value: {exc}") from None
    if patch < 8 or size < 4 or not np.all(std > 0):
        raise ContractError(f"{path}: patch_size, input_size and std must be positive")
    return kind, patch, size, mean, std


def _ride_units(path: str, meta: dict[str, str]) -> tuple[np.ndarray, np.ndarray] | None:
    """``rca.ride_units``, where present: knots ``cost`` (rising from 0 to 1) and ``value``
    (the ride measure, m/s², never falling), two or more of each."""
    if "rca.ride_units" not in meta:
        return None
    try:
        r = json.loads(meta["rca.ride_units"])
        cost = np.array(r["cost"], np.float64)
        value = np.array(r["value"], np.float64)
    except (ValueError, KeyError, TypeError) as exc:
        raise ContractError(f"{path}: bad rca.ride_units: {exc}") from None
    ok = (cost.ndim == 1 and cost.shape == value.shape and len(cost) >= 2
          and np.all(np.isfinite(cost)) and np.all(np.isfinite(value))
          and cost[0] == 0.0 and cost[-1] == 1.0 and np.all(np.diff(cost) > 0)
          and np.all(np.diff(value) >= 0) and value[0] >= 0)
    if not ok:
        raise ContractError(f"{path}: rca.ride_units must give knots 'cost' rising from 0 "
                            f"to 1 and as many 'value's, m/s², never falling")
    return cost, value


def _check_input(path: str, session, size: int) -> None:
    inputs = session.get_inputs()
    if len(inputs) != 1 or inputs[0].name != "patches":
        raise ContractError(f"{path}: the one input must be named 'patches'")
    shape = inputs[0].shape
    if inputs[0].type != "tensor(float)" or len(shape) != 4 or shape[1] != 3 \
            or shape[2] != size or shape[3] != size:
        raise ContractError(f"{path}: input 'patches' must be float32 N x 3 x {size} x {size}, "
                            f"is {inputs[0].type} {shape}")


def _check_test_run(path: str, session, head: Head, size: int) -> None:
    """Two rows of zeros in: every output has two rows of finite values (costs in [0, 1])."""
    probe = np.zeros((2, 3, size, size), np.float32)
    try:
        out = session.run(None, {"patches": probe})
    except Exception as exc:
        raise ContractError(f"{path}: the test run failed: {exc}") from None
    results = dict(zip((o.name for o in session.get_outputs()), out))
    for name, value in results.items():
        if value.shape[0] != 2 or not np.all(np.isfinite(value)):
            raise ContractError(f"{path}: output {name!r} of the test run is not 2 rows of "
                                f"finite values")
    for name in head.bounded:
        if name in results and not np.all((results[name] >= 0) & (results[name] <= 1)):
            raise ContractError(f"{path}: {name!r} of the test run is outside [0, 1]")
