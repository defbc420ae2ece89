"""Learning on the vehicle, the learner: the RCA model's head trained on new ground without
forgetting the old, written back into a contract-valid ONNX file.

What is learnt is the head only (the encoder and the cost layers after the trunk's pooled
features): the trunk is what the familiarity is measured in, so it stays fixed, and a
head of 15 k weights trains in milliseconds per step on one core.  The pooled features of
a patch come from the model itself (its graph's pooled tensor, read as an extra output).

- **New ground**: pooled features of patches paired with the spectrum the wheels later felt
  (``learning/pairing.py``), each labelled by ``rca-labels.onnx`` (training's formula).
- **Not forgetting**: the model's own familiarity bank (2048 pooled training patches) is
  the replay memory, its targets the head's outputs before any update (distillation): a
  step fits the new labels and keeps the old outputs.
- **Knowing it now**: the exported model's bank gains the new patches' features, so its
  confidence rises on the ground it has learnt.

Pure: no bus, no threads.  ``export`` writes the new file; the terrain service loads it
through its checked, warmed swap.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from learning.nets import CostNet

POOLED = "/Concat_1_output_0"      # the orderless pool of the trunk: the head's input
BANK = "onnx::MatMul_144"          # the standardised bank, transposed (192 x n)


class HeadAdapter:
    def __init__(self, model_path: str | Path, lr: float = 3e-3, seed: int = 0,
                 providers: list[str] | tuple[str, ...] = ("CPUExecutionProvider",)):
        import onnx
        from onnx import numpy_helper

        self.model = onnx.load(str(model_path))
        arr = {i.name: numpy_helper.to_array(i) for i in self.model.graph.initializer}
        torch.manual_seed(seed)
        net = CostNet()                  # the served head: its encoder and cost layers
        self.head = nn.Sequential(net.encoder, net.cost)
        missing = [n for n in (BANK, "familiarity.mean", "familiarity.std", *self._names().values())
                   if n not in arr]
        if missing:
            raise ValueError(f"{model_path}: not an rca model with a familiarity bank "
                             f"(lacks {', '.join(missing)})")
        self.head.load_state_dict({k: torch.from_numpy(arr[n].copy())
                                   for k, n in self._names().items()})
        self.mean, self.std = arr["familiarity.mean"], arr["familiarity.std"]
        self.bank = arr[BANK].T.copy()                                  # standardised, n x 192
        self.replay = torch.from_numpy(self.bank * self.std + self.mean).float()
        with torch.no_grad():
            self.replay_target = self.head(self.replay)
        self.new_x: list[np.ndarray] = []
        self.new_y: list[float] = []
        self._opt = torch.optim.Adam(self.head.parameters(), lr=lr)
        self._features = self._feature_session(providers)

    def _names(self) -> dict[str, str]:
        """The head's state-dict keys -> their initializers in the exported graph."""
        parts = ("net.encoder", "net.cost")
        return {k: f"{parts[int(k[0])]}{k[1:]}" for k in self.head.state_dict()}

    def _feature_session(self, providers):
        import onnx

        from shared.inference import open_session

        probe = onnx.ModelProto()
        probe.CopyFrom(self.model)
        probe.graph.output.append(onnx.helper.make_tensor_value_info(
            POOLED, onnx.TensorProto.FLOAT, ["N", 192]))
        return open_session(probe.SerializeToString(), 1, providers, "adapt features")

    def features(self, patches: np.ndarray) -> np.ndarray:
        """Normalised patches (N x 3 x S x S, as served) -> their pooled features."""
        return self._features.run([POOLED], {"patches": patches})[0]

    @property
    def metadata(self) -> dict[str, str]:
        """The model's metadata (its contract fields)."""
        return {p.key: p.value for p in self.model.metadata_props}

    def add(self, pooled: np.ndarray, cost: np.ndarray, keep: int | None = None) -> None:
        """Labelled patches of the ground crossed: pooled features and training's cost; the
        newest ``keep`` are kept."""
        self.new_x += list(np.asarray(pooled, np.float32))
        self.new_y += [float(c) for c in np.asarray(cost).ravel()]
        if keep is not None:
            self.new_x, self.new_y = self.new_x[-keep:], self.new_y[-keep:]

    def step(self, iterations: int = 50, batch: int = 64) -> float:
        """Fit the new labels and keep the old outputs on the replay memory (equal weight);
        the last step's loss."""
        if not self.new_x:
            return 0.0
        x = torch.from_numpy(np.stack(self.new_x))
        y = torch.tensor(self.new_y, dtype=torch.float32)[:, None]
        loss = torch.zeros(())
        for _ in range(iterations):
            i = torch.randint(0, len(x), (min(batch, len(x)),))
            j = torch.randint(0, len(self.replay), (batch,))
            loss = nn.functional.mse_loss(self.head(x[i]), y[i]) + \
                nn.functional.mse_loss(self.head(self.replay[j]), self.replay_target[j])
            self._opt.zero_grad()
            loss.backward()
            self._opt.step()
        return float(loss.detach())

    def export(self, path: str | Path) -> Path:
        """The model with the trained head, and the new patches in its familiarity bank."""
        import onnx
        from onnx import numpy_helper

        out = onnx.ModelProto()
        out.CopyFrom(self.model)
        inits = {i.name: i for i in out.graph.initializer}

        def put(name: str, value: np.ndarray) -> None:
            inits[name].CopyFrom(numpy_helper.from_array(np.ascontiguousarray(value, np.float32),
                                                         name))

        state = self.head.state_dict()
        for key, name in self._names().items():
            put(name, state[key].numpy())
        if self.new_x:
            bank = np.concatenate([self.bank, (np.stack(self.new_x) - self.mean) / self.std])
            put(BANK, bank.T)
            put("familiarity.bank_sq", (bank * bank).sum(1)[None, :])
        onnx.checker.check_model(out)
        path = Path(path)
        onnx.save(out, str(path))
        return path
