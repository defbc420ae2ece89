"""``rca train costs``: traversal costs from the vehicle-state classes (paper step 5).

    T_i^k = ω_k · Σ_d s_d · ⟨M^{d,k}, A_i^d⟩

A_i^d is sample i's amplitude spectrum on axis d (roll rate, pitch rate, Z
acceleration), M^{d,k} the mean spectrum of its class k on that axis.  The
axes have different units, so each is scaled by s_d = 1 / (the dataset's mean
⟨M^d, A_i^d⟩ over all samples): every axis weighs the same.  ω_k comes from
the settings; by default the classes are ranked by vibration energy
E_k = Σ_d s_d |M^{d,k}|² and ω_k = (rank + 1) / k.

T is a product of two spectra, so it grows with the square of the vibration
amplitude: gravel would dwarf everything and pavers, tactile paving and
asphalt would all cost about nothing.  The cost is therefore √(T / T_ref),
linear in amplitude, clipped to [0, 1]; T_ref is T's 99th percentile on the
training data.  Everything the normalisation needs is stored in the table, so
costs of another dataset computed with it compare.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from shared.spectra import AXES


@dataclass
class CostTable:
    means: list[list[float]]        # k x 387: M^{·,k}
    axis_scale: list[float]         # s_d
    weights: list[float]            # ω_k
    energy: list[float]             # E_k
    reference: float                # T_ref

    def raw(self, spectra: np.ndarray, classes: np.ndarray) -> np.ndarray:
        a = _axes(spectra)                                           # n x d x bins
        m = _axes(np.asarray(self.means))[classes]                   # n x d x bins
        dot = (a * m).sum(2) @ np.asarray(self.axis_scale)           # n
        return np.asarray(self.weights)[classes] * dot

    def cost(self, spectra: np.ndarray, classes: np.ndarray) -> np.ndarray:
        return np.clip(np.sqrt(np.maximum(self.raw(spectra, classes), 0) / self.reference), 0.0,
                       1.0).astype(np.float32)

    def to_dict(self) -> dict:
        return asdict(self)


def _axes(spectra: np.ndarray) -> np.ndarray:
    s = np.asarray(spectra, np.float64)
    return s.reshape(len(s), len(AXES), -1)


def fit_costs(spectra: np.ndarray, classes: np.ndarray, k: int, weights: list[float] | None = None,
              percentile: float = 99.0) -> CostTable:
    a = _axes(spectra)
    overall = a.mean(0)
    scale = 1.0 / np.maximum((a * overall).sum(2).mean(0), 1e-12)
    means = np.stack([a[classes == c].mean(0) if np.any(classes == c) else overall
                      for c in range(k)])
    energy = ((means ** 2).sum(2) * scale).sum(1)
    if weights:
        if len(weights) != k:
            raise ValueError(f"costs.weights has {len(weights)} values for {k} classes")
        omega = np.asarray(weights, float)
    else:
        rank = np.argsort(np.argsort(energy))
        omega = (rank + 1.0) / k
    table = CostTable(means.reshape(k, -1).tolist(), scale.tolist(), omega.tolist(),
                      energy.tolist(), 1.0)
    raw = table.raw(spectra, classes)
    table.reference = float(max(np.percentile(raw, percentile), 1e-12))
    return table
