"""``rca train clusters``: unsupervised vehicle-state classes (paper step 4).

1. Visual features: a texture encoder (``nets.TextureEncoder``) trained
   self-supervised on our own patches with SimCLR's contrastive loss (two random
   crops / mirrors / brightness changes of a patch are the same texture).  The
   paper uses DEP with ImageNet weights; none can be downloaded here, and a
   contrastive texture encoder on the vehicle's own ground needs no labels.
2. k-means on the visual features: the visual clusters, the prior for negatives.
3. Triplets: anchor i, a positive among its nearest visual neighbours (another
   window), a negative from a *different* visual cluster.
4. The Siamese spectrum encoder (hidden 32) trained on the triplets' spectra with
   reconstruction + α·triplet(margin γ).
5. PCA of the codes, then k-means (scikit-learn) into k vehicle-state classes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.nn import functional as F

from learning.nets import SpectrumAutoencoder, TextureEncoder
from training.common import batches, fit, flip, nt_xent, predict, seed_all
from training.settings import TrainSettings


def _views(x: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    """A random crop (60-100 % of the area) resized back, mirrored half the time, with a
    brightness and contrast change: what does not change a texture."""
    n, _, s, _ = x.shape
    c = int(s * math.sqrt(0.6 + 0.4 * float(torch.rand(1, generator=gen))))
    ox = torch.randint(0, s - c + 1, (n,), generator=gen)
    oy = torch.randint(0, s - c + 1, (n,), generator=gen)
    crops = torch.stack([x[i, :, oy[i]:oy[i] + c, ox[i]:ox[i] + c] for i in range(n)])
    out = F.interpolate(crops, size=(s, s), mode="bilinear", align_corners=False)
    gain = 1 + 0.3 * (torch.rand(n, 1, 1, 1, generator=gen) - 0.5)
    bias = 0.3 * (torch.rand(n, 1, 1, 1, generator=gen) - 0.5)
    return flip(out * gain + bias, gen)


def train_texture(x: torch.Tensor, s: TrainSettings, work: Path, device, progress=True):
    seed_all(s.seed)
    t = s.texture
    enc = TextureEncoder().to(device)
    opt = torch.optim.Adam(enc.parameters(), lr=t.lr)
    gen = torch.Generator().manual_seed(s.seed)

    def epoch(e):
        total = 0.0
        parts = batches(len(x), t.batch, e, s.seed)
        for idx in parts:
            xb = x[idx]
            a, b = _views(xb, gen).to(device), _views(xb, gen).to(device)
            loss = nt_xent(enc(a), enc(b), t.temperature)
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item()
        return {"nt_xent": total / len(parts)}

    history = fit("texture", work, s.digest("dataset", "texture"), enc, opt, t.epochs, epoch,
                  progress)
    return enc, history


def select_triplets(features: np.ndarray, visual: np.ndarray, windows: np.ndarray,
                    neighbours: int, rng: np.random.Generator) -> np.ndarray:
    """(anchor, positive, negative) rows: the positive among the anchor's ``neighbours``
    nearest visual neighbours from another window, the negative from another visual
    cluster (never the anchor's).  Anchors with no valid pick are left out."""
    from sklearn.neighbors import NearestNeighbors

    n = len(features)
    k = min(n, neighbours + 8)
    nn_idx = NearestNeighbors(n_neighbors=k).fit(features).kneighbors(features,
                                                                      return_distance=False)
    by_cluster = {c: np.flatnonzero(visual != c) for c in np.unique(visual)}
    rows = []
    for a in range(n):
        cand = [j for j in nn_idx[a] if j != a and windows[j] != windows[a]][:neighbours]
        others = by_cluster[visual[a]]
        if not cand or not len(others):
            continue
        rows.append((a, cand[rng.integers(len(cand))], others[rng.integers(len(others))]))
    return np.array(rows, np.int64).reshape(-1, 3)


def train_siamese(spectra_z: np.ndarray, triplets_for_epoch, s: TrainSettings, work: Path,
                  device, progress=True):
    seed_all(s.seed)
    c = s.clusters
    net = SpectrumAutoencoder(spectra_z.shape[1], c.hidden).to(device)
    opt = torch.optim.Adam(net.parameters(), lr=c.lr, weight_decay=c.weight_decay)
    y = torch.from_numpy(spectra_z)

    def epoch(e):
        trip = triplets_for_epoch(e)
        rec_sum = tri_sum = 0.0
        parts = batches(len(trip), c.batch, e, s.seed)
        for idx in parts:
            a, p, n = (y[trip[idx, j]].to(device) for j in range(3))
            (za, ra), (zp, rp), (zn, rn) = net(a), net(p), net(n)
            rec = (F.mse_loss(ra, a) + F.mse_loss(rp, p) + F.mse_loss(rn, n)) / 3
            tri = F.relu(((za - zp) ** 2).sum(1) - ((za - zn) ** 2).sum(1) + c.gamma).mean()
            loss = rec + c.alpha * tri
            opt.zero_grad()
            loss.backward()
            opt.step()
            rec_sum += rec.item()
            tri_sum += tri.item()
        return {"reconstruction": rec_sum / len(parts), "triplet": tri_sum / len(parts)}

    history = fit("siamese", work, s.digest("dataset", "texture", "clusters"), net, opt,
                  c.epochs, epoch, progress)
    return net, history


@dataclass
class Clustering:
    """The fitted vehicle-state classifier: spectrum -> Siamese code -> PCA -> k-means."""

    net: SpectrumAutoencoder
    pca: Any          # sklearn's PCA and KMeans (imported when fitted)
    kmeans: Any

    def codes(self, spectra_z: np.ndarray) -> np.ndarray:
        return predict(self.net.encoder, torch.from_numpy(spectra_z), "cpu").numpy()


def fit_clusters(net, spectra_z: np.ndarray, train: np.ndarray, k: int, s: TrainSettings
                 ) -> Clustering:
    from sklearn.cluster import KMeans
    from sklearn.decomposition import PCA

    net = net.cpu().eval()
    codes = predict(net.encoder, torch.from_numpy(spectra_z[train]), "cpu").numpy()
    pca = PCA(n_components=min(s.clusters.pca, codes.shape[1], len(codes)),
              random_state=s.seed).fit(codes)
    km = KMeans(n_clusters=k, n_init=10, random_state=s.seed).fit(pca.transform(codes))
    return Clustering(net, pca, km)


def cluster_accuracy(labels: np.ndarray, clusters: np.ndarray) -> float:
    """The best one-to-one matching of clusters to classes (Hungarian), as a share."""
    from scipy.optimize import linear_sum_assignment

    classes, li = np.unique(labels, return_inverse=True)
    ks, ki = np.unique(clusters, return_inverse=True)
    table = np.zeros((len(ks), len(classes)), np.int64)
    np.add.at(table, (ki, li), 1)
    r, c = linear_sum_assignment(-table)
    return float(table[r, c].sum() / len(labels))


def scores(labels: np.ndarray, clusters: np.ndarray) -> dict[str, float]:
    from sklearn.metrics import normalized_mutual_info_score

    return {"nmi": float(normalized_mutual_info_score(labels, clusters)),
            "accuracy": cluster_accuracy(labels, clusters), "n": int(len(labels))}
