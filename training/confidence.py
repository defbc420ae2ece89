"""Does the confidence know what the model does not know?  Each ground on its own.

Each ground is laid as a 40 x 16 m field of that ground alone (calibration-strip
parameters, ``services/sim/calibrate.py``) and driven straight by the scripted route;
every ``every_s`` of sim time the camera frame goes through the terrain service's core
with the ``rca`` backend, and every patch's served confidence and cost is kept.  The
grounds no training drive has (``UNSEEN``) against the trained ones give the AUROC of
1 - confidence.

    python -m training.confidence [--model models/rca.onnx] [--frames 8]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from services.sim.calibrate import STRIPS
from services.sim.scenario import Region, Scenario
from services.sim.terrain import UNSEEN
from services.stack.compose import make_core
from shared import messages as m
from shared.config import VehicleConfig, load_config


def field(params: dict) -> Scenario:
    return Scenario(name=f"field_{params['terrain']}", size=(40.0, 16.0), start=(1.0, 8.0, 0.0),
                    background=params["terrain"],
                    regions=[Region(id="field", rect=(0.0, 0.0, 40.0, 16.0), **params)],
                    route=[(39.0, 8.0)], route_speed=1.0)


def patches(params: dict, cfg: VehicleConfig, model: str, frames: int, every_s: float = 1.5,
            seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(confidence, cost) of every patch of ``frames`` camera frames over one ground."""
    core = make_core("terrain", cfg, backend="rca", model_path=model)
    sim = make_core("sim", cfg, scenario=field(params), seed=seed)
    conf: list[np.ndarray] = []
    cost: list[np.ndarray] = []
    next_ns = int(2e9)                       # under way first
    while len(conf) < frames and not sim.route_done:
        sim.step()
        if sim.t_ns >= next_ns:
            next_ns += int(every_s * 1e9)
            image_cost, _ = core.on_image(m.Image.from_array(m.Header(stamp=sim.t_ns),
                                                             sim.render_now()))
            assert image_cost.confidence is not None, f"{model} has no confidence output"
            conf.append(image_cost.confidence)
            cost.append(image_cost.cost)
    return np.concatenate(conf), np.concatenate(cost)


def measure(cfg: VehicleConfig, model: str, frames: int = 8, seed: int = 0) -> dict:
    from sklearn.metrics import roc_auc_score

    grounds: dict[str, dict] = {}
    for label, params in STRIPS:
        conf, cost = patches(params, cfg, model, frames, seed=seed)
        grounds[label] = {"terrain": params["terrain"], "unseen": params["terrain"] in UNSEEN,
                          "confidence": conf, "cost": cost}
    unseen = np.concatenate([g["confidence"] for g in grounds.values() if g["unseen"]])
    seen = np.concatenate([g["confidence"] for g in grounds.values() if not g["unseen"]])
    y = np.r_[np.ones(len(unseen)), np.zeros(len(seen))]
    return {"auroc": float(roc_auc_score(y, 1.0 - np.r_[unseen, seen])),
            "mean_confidence_trained": float(seen.mean()),
            "mean_confidence_unseen": float(unseen.mean()),
            "patches": {"trained": int(len(seen)), "unseen": int(len(unseen))},
            "grounds": {k: {"terrain": g["terrain"], "unseen": g["unseen"],
                            "confidence": float(g["confidence"].mean()),
                            "below_half": float(np.mean(g["confidence"] < 0.5)),
                            "cost": float(g["cost"].mean())} for k, g in grounds.items()}}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default="models/rca.onnx")
    p.add_argument("--frames", type=int, default=8, help="camera frames per ground")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    out = measure(load_config(env={}), args.model, args.frames, args.seed)
    print("| ground | trained on | mean confidence | below 0.5 | mean cost |")
    print("|---|---|---|---|---|")
    for k, g in out["grounds"].items():
        print(f"| {k} | {'no' if g['unseen'] else 'yes'} | {g['confidence']:.3f} | "
              f"{100 * g['below_half']:.0f} % | {g['cost']:.3f} |")
    print(json.dumps({k: v for k, v in out.items() if k != "grounds"}, indent=1))


if __name__ == "__main__":
    main()
