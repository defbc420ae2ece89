"""Learning on the vehicle against a reference trained offline on drives that include the new
ground (docs/adaptation.md; the issue's "It learns fast" and "It does not forget").

The rules, written before any run:

- **The reference model**: ``rca train all --profile paper`` on the two training drives of
  ``make models`` (``collect``, seeds 0 and 1) and one drive of ``collect_unseen`` (seed 0:
  cobbles and mulch, two variants each, as many metres per ground as the two collect drives
  give each of theirs); nothing else differs from how the shipped models are made::

      rca sim --scenario collect --seed 0 --jpeg 90 --record R/collect_s0.mcap
      rca sim --scenario collect --seed 1 --jpeg 90 --record R/collect_s1.mcap
      rca sim --scenario collect_unseen --seed 0 --jpeg 90 --record R/collect_unseen_s0.mcap
      rca train all R/collect_s0.mcap R/collect_s1.mcap R/collect_unseen_s0.mcap \\
          -o R/models --profile paper

- **The adapted models**: for each new ground, the last model ``rca adapt`` exports over a
  38 m field drive of it, starting from the shipped model (seed 0;
  ``services.stack.adapting.adaptation_drive``, as ``scripts/adapt_closed_loop.py`` runs
  it: ``[adapt]`` defaults but ``export_every_s = 10``).
- **Measured**: every patch of 8 camera frames, 1.5 s apart, of a field of each ground of
  the calibration strips (``training.confidence.measure``), seed 1, so no frame the learner
  saw; each model's mean served cost (ride units) and confidence per ground.
- **The verdicts**: on each new ground, the adapted model's cost within 0.1 of the
  reference's, and its confidence ≥ 0.7; on every trained ground, its cost within 0.05 of
  the shipped model's.

    python scripts/adapt_reference.py --reference R/models/rca.onnx [--frames 8]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

MODELS = Path(__file__).resolve().parents[1] / "models"


def main() -> int:
    from services.sim.terrain import UNSEEN
    from services.stack.adapting import adaptation_drive
    from shared.config import load_config
    from training.confidence import field, measure

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reference", required=True, help="the reference rca.onnx")
    parser.add_argument("--frames", type=int, default=8)
    args = parser.parse_args()
    cfg = load_config(env={})
    with tempfile.TemporaryDirectory() as tmp:
        models = Path(tmp)
        for name in ("rca.onnx", "rca-labels.onnx"):
            shutil.copyfile(MODELS / name, models / name)
        paths = {"shipped": models / "rca.onnx"}
        for ground in UNSEEN:
            paths[f"adapted on {ground}"] = adaptation_drive(models, field({"terrain": ground}), cfg)
        paths["reference"] = Path(args.reference)
        out = {label: measure(cfg, str(path), args.frames, seed=1)["grounds"]
               for label, path in paths.items()}
    grounds = out["shipped"]
    print("| ground | trained on | " + " | ".join(f"{label} cost / confidence" for label in out)
          + " |")
    print("|---|---|" + "---|" * len(out))
    for g, row in grounds.items():
        cells = " | ".join(f"{out[label][g]['cost']:.3f} / {out[label][g]['confidence']:.2f}"
                           for label in out)
        print(f"| {g} | {'no' if row['unseen'] else 'yes'} | {cells} |")
    for ground in UNSEEN:
        adapted = out[f"adapted on {ground}"]
        [label] = [g for g, row in grounds.items() if row["terrain"] == ground]
        diff = adapted[label]["cost"] - out["reference"][label]["cost"]
        conf = adapted[label]["confidence"]
        moved = max(abs(adapted[g]["cost"] - grounds[g]["cost"])
                    for g, row in grounds.items() if not row["unseen"])
        print(f"adapted on {ground}: cost - reference's {diff:+.3f} (within 0.1: "
              f"{abs(diff) <= 0.1}); confidence {conf:.2f} (>= 0.7: {conf >= 0.7}); the trained "
              f"grounds move by {moved:.3f} at most (<= 0.05: {moved <= 0.05})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
