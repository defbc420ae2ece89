"""The networks, small enough to train on two CPU cores and to serve at camera rate.

``Trunk`` is the patch feature extractor the cost model, the semantic baseline
and the texture encoder share (as an architecture, not weights): four 3x3
conv-BN-ReLU stages of stride 2.  Texture is orderless, so the texture encoder
pools each channel's mean *and* standard deviation over the image, the first
and second order statistics DEP's encoding layer is built on.
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

WIDTHS = (16, 32, 64, 96)


class Trunk(nn.Module):
    def __init__(self, widths=WIDTHS):
        super().__init__()
        layers, cin = [], 3
        for w in widths:
            layers += [nn.Conv2d(cin, w, 3, stride=2, padding=1, bias=False), nn.BatchNorm2d(w),
                       nn.ReLU(inplace=True)]
            cin = w
        self.net = nn.Sequential(*layers)
        self.out_channels = cin

    def forward(self, x):
        return self.net(x)


def orderless_pool(fmap: torch.Tensor) -> torch.Tensor:
    """Per channel mean and standard deviation over the image: N x 2C."""
    flat = fmap.flatten(2)
    return torch.cat([flat.mean(2), flat.std(2)], 1)


class TextureEncoder(nn.Module):
    """Self-supervised texture features (SimCLR-style), the stand-in for DEP."""

    def __init__(self, dim: int = 64):
        super().__init__()
        self.trunk = Trunk()
        c = 2 * self.trunk.out_channels
        self.head = nn.Sequential(nn.Linear(c, 128), nn.ReLU(inplace=True), nn.Linear(128, dim))

    def features(self, x):
        return F.normalize(orderless_pool(self.trunk(x)), dim=1)

    def forward(self, x):
        return F.normalize(self.head(orderless_pool(self.trunk(x))), dim=1)


class SpectrumAutoencoder(nn.Module):
    """The Siamese spectrum encoder (hidden size 32) with its reconstruction decoder."""

    def __init__(self, n_in: int = 387, hidden: int = 32):
        super().__init__()
        self.encoder = nn.Sequential(nn.Linear(n_in, 128), nn.ReLU(inplace=True),
                                     nn.Linear(128, hidden))
        self.decoder = nn.Sequential(nn.Linear(hidden, 128), nn.ReLU(inplace=True),
                                     nn.Linear(128, n_in))

    def forward(self, x):
        z = self.encoder(x)
        return z, self.decoder(z)


class CostNet(nn.Module):
    """Patch -> features -> encoder -> spectrum decoder and cost decoder (paper step 6)."""

    def __init__(self, n_spectrum: int = 387, hidden: int = 32):
        super().__init__()
        self.trunk = Trunk()
        c = 2 * self.trunk.out_channels
        self.encoder = nn.Sequential(nn.Linear(c, 64), nn.ReLU(inplace=True),
                                     nn.Linear(64, hidden), nn.ReLU(inplace=True))
        self.spectrum = nn.Sequential(nn.Linear(hidden, 128), nn.ReLU(inplace=True),
                                      nn.Linear(128, n_spectrum))
        self.cost = nn.Sequential(nn.Linear(hidden, 16), nn.ReLU(inplace=True), nn.Linear(16, 1),
                                  nn.Sigmoid())

    def forward(self, x):
        z = self.encoder(orderless_pool(self.trunk(x)))
        return self.spectrum(z), self.cost(z)


class SemanticNet(nn.Module):
    """The semantic baseline: patch -> terrain class logits."""

    def __init__(self, n_classes: int):
        super().__init__()
        self.trunk = Trunk()
        c = 2 * self.trunk.out_channels
        self.head = nn.Sequential(nn.Linear(c, 64), nn.ReLU(inplace=True),
                                  nn.Linear(64, n_classes))

    def forward(self, x):
        return self.head(orderless_pool(self.trunk(x)))


class Familiarity(nn.Module):
    """How familiar a patch is to the training data: the mean distance ``d`` of its pooled
    trunk features (standardised by the training statistics) to their ``k`` nearest in a
    bank of training patches, as the confidence 2^-(d / d95)^2: 1 on the training data,
    0.5 where ``d`` is the 95th percentile of the held-out training patches' distances."""

    def __init__(self, bank, mean, std, k: int, d95: float):
        super().__init__()
        self.k, self.d95 = int(k), float(d95)
        bank = (torch.as_tensor(bank, dtype=torch.float32) - torch.as_tensor(mean)) \
            / torch.as_tensor(std)
        self.register_buffer("bank", bank)
        self.register_buffer("bank_sq", (bank * bank).sum(1)[None, :])
        self.register_buffer("mean", torch.as_tensor(mean, dtype=torch.float32))
        self.register_buffer("std", torch.as_tensor(std, dtype=torch.float32))

    def distance(self, pooled):
        f = (pooled - self.mean) / self.std
        d2 = (f * f).sum(1, keepdim=True) + self.bank_sq - 2.0 * f @ self.bank.T
        nearest = torch.topk(torch.clamp(d2, min=0.0), self.k, dim=1, largest=False).values
        return torch.sqrt(nearest).mean(1)

    def forward(self, pooled):
        r = self.distance(pooled) / self.d95
        return torch.exp(-math.log(2.0) * r * r)[:, None]


class ServedCost(nn.Module):
    """What is exported: normalised patches in, ``cost`` N x 1, ``spectrum`` N x 387
    amplitudes (the spectrum head predicts standardised log amplitudes) and, with a
    :class:`Familiarity`, ``confidence`` N x 1 out."""

    def __init__(self, net: CostNet, log_mean, log_std, eps: float,
                 familiarity: Familiarity | None = None):
        super().__init__()
        self.net, self.eps, self.familiarity = net, float(eps), familiarity
        self.register_buffer("log_mean", torch.as_tensor(log_mean, dtype=torch.float32))
        self.register_buffer("log_std", torch.as_tensor(log_std, dtype=torch.float32))

    def forward(self, patches):
        pooled = orderless_pool(self.net.trunk(patches))
        z = self.net.encoder(pooled)
        spectrum = torch.clamp(torch.exp(self.net.spectrum(z) * self.log_std + self.log_mean)
                               - self.eps, min=0.0)
        if self.familiarity is None:
            return self.net.cost(z), spectrum
        return self.net.cost(z), spectrum, self.familiarity(pooled)
