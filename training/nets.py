"""The networks, small enough to train on two CPU cores and to serve at camera rate.

``Trunk`` is the patch feature extractor the cost model, the semantic baseline
and the texture encoder share (as an architecture, not weights): four 3x3
conv-BN-ReLU stages of stride 2.  Texture is orderless, so the texture encoder
pools each channel's mean *and* standard deviation over the image, the first
and second order statistics DEP's encoding layer is built on.
"""

from __future__ import annotations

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


class ServedCost(nn.Module):
    """What is exported: normalised patches in, ``cost`` N x 1 and ``spectrum`` N x 387
    amplitudes out (the spectrum head predicts standardised log amplitudes)."""

    def __init__(self, net: CostNet, log_mean, log_std, eps: float):
        super().__init__()
        self.net, self.eps = net, float(eps)
        self.register_buffer("log_mean", torch.as_tensor(log_mean, dtype=torch.float32))
        self.register_buffer("log_std", torch.as_tensor(log_std, dtype=torch.float32))

    def forward(self, patches):
        z, cost = self.net(patches)
        return cost, torch.clamp(torch.exp(z * self.log_std + self.log_mean) - self.eps, min=0.0)
