"""Terrain classes: how each kind of ground feels (height profile, softness) and looks.

Feel and look come from the same few physical parameters, so a learner has
something real to find and variation inside a class is honest:

- **gravel** ``stone_size`` (m): the photo is tiled so ~20 stones span a tile
  (bigger stones look bigger), and the surface roughness grows with the
  stone size squared; loose stones add rolling resistance and sinkage.
- **grass** ``grass_height`` (m): a lawn is soft ground on uneven soil.  The soil
  under it has the long-wavelength roughness of ISO 8608 class C–D (a measured
  agricultural field: Gd(n0) ≈ 645e-6 m³), more the longer the grass is let
  grow; a wheel sinks in by an amount that differs from spot to spot (soft
  spots, so the chair rolls and pitches as it sinks) and rolling resistance is
  several times asphalt's (Koontz et al., JRRD 2005).  Taller grass is tiled
  coarser, darker and more contrasted.  A lidar sees the vegetation: its points
  return from the canopy (the more, the taller it grows) or from the soil.
- **pavers** ``wear`` (0 new .. 1 worn): worn pavers have faded colour and
  contrast, deeper joints and more uneven stones.
- **tactile** truncated domes as built to ADA 2010 §705.1: height 5.1 mm, base
  diameter ``dome_base`` (23–36 mm), top 60 % of the base, centre spacing
  ``dome_spacing`` (41–61 mm); drawn where they stand.
- **asphalt**, **curb**, **ramp**: smooth; curbs and ramps carry an
  ``elevation`` (a ramp rises linearly to ``elevation_to`` along ``ramp_axis``).

Roughness follows ISO 8608: a random surface whose profiles have the
displacement PSD Gd(n) = Gd(n0)·(n/n0)^-w, n0 = 0.1 cycles/m, synthesised on a
periodic 5.12 m tile at 1 cm.  ``gd_n0`` (m³) or ``iso_class`` overrides a
class's default.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import cv2
import numpy as np
from pydantic import Field

from shared.config import Section

CLASSES = ("asphalt", "pavers", "tactile", "gravel", "grass", "curb", "ramp")
TEXTURES = Path(__file__).resolve().parent / "textures"
ISO_8608 = {"A": 16e-6, "B": 64e-6, "C": 256e-6, "D": 1024e-6, "E": 4096e-6}  # Gd(n0), m^3
N0 = 0.1
TILE = 512          # height tile, samples
TILE_RES = 0.01     # m per height sample
SOFT_RES = 0.02     # m per sample of the soft-spot field (a 10 m tile)
SOFT_SPREAD = 0.6   # the sinkage varies by this fraction (1 std) from spot to spot
DOME_TOP = 0.6      # a dome's flat top over its base (ADA: 50-65 %)
CANOPY_FULL = 0.3   # m: vegetation this tall returns every lidar beam from its canopy


class TerrainParams(Section):
    """The parameters a region may set; ``None`` takes the class default."""

    terrain: Literal[CLASSES]  # type: ignore[valid-type]
    iso_class: Literal["A", "B", "C", "D", "E"] | None = None
    gd_n0: float | None = Field(default=None, gt=0, description="Gd(n0), m^3")
    waviness: float | None = Field(default=None, gt=0.5, lt=3.5)
    elevation: float = Field(default=0.0, ge=-1, le=1, description="m")
    elevation_to: float | None = Field(default=None, ge=-1, le=1, description="ramp top, m")
    ramp_axis: Literal["x", "y", "-x", "-y"] = "x"
    stone_size: float = Field(default=0.02, gt=0.003, le=0.1)
    grass_height: float = Field(default=0.06, gt=0, le=0.4)
    wear: float = Field(default=0.2, ge=0, le=1)
    dome_spacing: float = Field(default=0.05, gt=0.02, le=0.2, description="m, centres")
    dome_height: float = Field(default=0.0051, gt=0, le=0.02, description="m")
    dome_base: float = Field(default=0.03, gt=0.005, le=0.1, description="m, diameter")
    sinkage: float | None = Field(default=None, ge=0, le=0.1, description="m")
    rolling_resistance: float | None = Field(default=None, ge=0, le=0.5)
    damping_scale: float | None = Field(default=None, gt=0, le=10)
    texture_scale: float | None = Field(default=None, gt=0, le=10, description="m per tile")
    tint: tuple[int, int, int] | None = None
    contrast: float | None = Field(default=None, ge=0, le=3)


class Terrain:
    """A region's resolved parameters, height function and appearance."""

    def __init__(self, p: TerrainParams, seed: int):
        self.p = p
        self.kind = p.terrain
        rng = np.random.default_rng(seed)
        d = _defaults(p)
        self.gd_n0 = p.gd_n0 or (ISO_8608[p.iso_class] if p.iso_class else d["gd_n0"])
        self.waviness = p.waviness or d["waviness"]
        self.sinkage = d["sinkage"] if p.sinkage is None else p.sinkage
        self.rolling_resistance = (d["rolling_resistance"] if p.rolling_resistance is None
                                   else p.rolling_resistance)
        self.damping_scale = p.damping_scale or d["damping_scale"]
        self.texture_scale = p.texture_scale or d["texture_scale"]
        self.tint = np.array(p.tint or d["tint"], dtype=np.float32)
        self.contrast = d["contrast"] if p.contrast is None else p.contrast
        self.tile = random_surface(rng, self.gd_n0, self.waviness).astype(np.float32)
        # soft spots: a smooth field of unit spread that scales the sinkage from place to place
        soft = random_surface(rng, 1.0, 3.0)
        self._soft = (soft / soft.std()).astype(np.float32)
        self._texture = self._make_texture(rng)

    # --- feel -----------------------------------------------------------------------------

    def roughness(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Height (m) of the surface texture at world points: random field + periodic part.

        Sinkage is not in it: the vehicle applies it, gradually (``SimCore``)."""
        h = _bilinear_wrap(self.tile, x / TILE_RES, y / TILE_RES)
        if self.kind == "tactile":
            s = self.p.dome_spacing
            dx = np.mod(x, s) - s / 2
            dy = np.mod(y, s) - s / 2
            r = np.hypot(dx, dy)
            base = min(self.p.dome_base, 0.95 * s) / 2     # dome base radius
            top = DOME_TOP * base                           # the flat top
            h = h + self.p.dome_height * np.clip((base - r) / (base - top), 0.0, 1.0)
        elif self.kind == "pavers":
            h = h + self._paver_profile(x, y)
        return h

    def sinkage_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """How deep a wheel sinks here: the class's sinkage scaled by the soft-spot field."""
        if self.sinkage <= 0:
            return np.zeros(np.shape(x))
        soft = _bilinear_wrap(self._soft, x / SOFT_RES, y / SOFT_RES)
        return self.sinkage * np.clip(1.0 + SOFT_SPREAD * soft, 0.2, 2.5)

    def canopy(self, x: np.ndarray, rng) -> np.ndarray:
        """Height above the soil of lidar returns on this ground (0 where it is bare): a
        return hits the canopy near the top with probability rising with the height, else
        it goes through to near the soil."""
        if self.kind != "grass":
            return np.zeros(np.shape(x))
        h = self.p.grass_height
        n = np.size(x)
        top = rng.random(n) < min(1.0, h / CANOPY_FULL)
        depth = np.where(top, np.clip(rng.normal(0.8, 0.12, n), 0, 1),
                         np.clip(rng.normal(0.15, 0.1, n), 0, 1))
        return h * depth

    def _paver_profile(self, x, y):
        """Running-bond pavers 0.073 x 0.25 m: joints and per-stone unevenness, deeper when worn."""
        w, length, joint = 0.073, 0.25, 0.006
        col = np.floor(x / w)
        shifted = y + (col % 2) * length / 2
        row = np.floor(shifted / length)
        in_joint = (np.mod(x, w) < joint) | (np.mod(shifted, length) < joint)
        depth = 0.002 + 0.006 * self.p.wear
        stone = _hash01(col, row) - 0.5
        uneven = (0.0008 + 0.003 * self.p.wear) * stone
        return np.where(in_joint, -depth, uneven)

    # --- look -----------------------------------------------------------------------------

    def _make_texture(self, rng) -> np.ndarray:
        """A grayscale tile (float32, mean ~0.5) of this terrain, before tint and contrast."""
        kind = self.kind
        if kind in ("grass", "gravel", "pavers"):
            photo = {"grass": "grass", "gravel": "gravel", "pavers": "brick"}[kind]
            img = cv2.imread(str(TEXTURES / f"{photo}.png"), cv2.IMREAD_GRAYSCALE)
            if img is None:
                raise FileNotFoundError(TEXTURES / f"{photo}.png")
            return img.astype(np.float32) / 255.0
        n = 512
        if kind == "tactile":
            yy, xx = np.mgrid[0:n, 0:n] / n * 8.0          # 8 domes per tile
            r = np.hypot(np.mod(xx, 1) - 0.5, np.mod(yy, 1) - 0.5)
            base = min(self.p.dome_base, 0.95 * self.p.dome_spacing) / 2 / self.p.dome_spacing
            dome = np.clip((base - r) / (base * (1 - DOME_TOP)), 0, 1)
            shade = 0.45 + 0.3 * dome - 0.12 * ((r > 0.8 * base) & (r < 1.1 * base))  # dark rim
            return (shade + rng.normal(0, 0.03, (n, n))).astype(np.float32)
        # asphalt, curb (concrete), ramp: band-limited noise, asphalt with bright aggregate
        noise = cv2.GaussianBlur(rng.normal(0, 1, (n, n)).astype(np.float32), (0, 0), 1.2)
        tex = 0.5 + 0.12 * noise / noise.std()
        if kind == "asphalt":
            speckle = rng.random((n, n)) < 0.02
            tex[speckle] += 0.35
        if kind == "ramp":
            tex += 0.08 * (np.mod(np.arange(n), 32) < 3)[:, None]   # grooves across the ramp
        return tex.astype(np.float32)

    def texture(self, res: float) -> np.ndarray:
        """The RGB tile (uint8) at ``res`` metres per pixel."""
        px = max(4, int(round(self.texture_scale / res)))
        g = cv2.resize(self._texture, (px, px), interpolation=cv2.INTER_AREA)
        g = 0.5 + (g - g.mean()) * self.contrast
        rgb = g[..., None] * 2.0 * self.tint[None, None, :]
        return np.clip(rgb, 0, 255).astype(np.uint8)


def _defaults(p: TerrainParams) -> dict:
    k = p.terrain
    if k == "gravel":
        s = p.stone_size / 0.02
        return dict(gd_n0=60e-6 * s * s, waviness=1.3, sinkage=0.004 * s,
                    rolling_resistance=0.03 + 0.02 * s, damping_scale=1.0,
                    texture_scale=22 * p.stone_size, tint=(150, 143, 130), contrast=1.0)
    if k == "grass":
        h = p.grass_height
        # unmown ground is rougher and clumpier (tussocks): more short-wavelength relief
        return dict(gd_n0=150e-6 + 2000e-6 * h, waviness=2.0 - 2.0 * h, sinkage=0.25 * h,
                    rolling_resistance=0.04 + 0.8 * h, damping_scale=1.0 + 4 * h,
                    texture_scale=0.35 + 3.0 * h,
                    tint=(max(40, 95 - 200 * h), max(70, 150 - 250 * h), max(20, 55 - 150 * h)),
                    contrast=0.8 + 2.0 * h)
    if k == "pavers":
        w = p.wear
        return dict(gd_n0=16e-6, waviness=2.0, sinkage=0.0, rolling_resistance=0.015,
                    damping_scale=1.0, texture_scale=1.0,
                    tint=(160 - 40 * w, 90 + 20 * w, 75 + 30 * w), contrast=1.1 - 0.6 * w)
    if k == "tactile":
        return dict(gd_n0=8e-6, waviness=2.0, sinkage=0.0, rolling_resistance=0.02,
                    damping_scale=1.0, texture_scale=8 * p.dome_spacing, tint=(215, 185, 45),
                    contrast=1.0)
    if k == "asphalt":
        return dict(gd_n0=8e-6, waviness=2.0, sinkage=0.0, rolling_resistance=0.012,
                    damping_scale=1.0, texture_scale=0.6, tint=(78, 78, 82), contrast=1.0)
    return dict(gd_n0=8e-6, waviness=2.0, sinkage=0.0, rolling_resistance=0.012,     # curb, ramp
                damping_scale=1.0, texture_scale=1.0, tint=(165, 163, 158), contrast=0.8)


def random_surface(rng, gd_n0: float, waviness: float, n: int = TILE,
                   res: float = TILE_RES) -> np.ndarray:
    """A periodic n x n height tile whose profiles follow Gd(n0)·(n/n0)^-w (ISO 8608)."""
    k = np.fft.fftfreq(n, d=res)
    kappa = np.hypot(k[None, :], k[:, None])
    kappa[0, 0] = np.inf
    spectrum = kappa ** (-(waviness + 1.0) / 2.0)
    field = np.fft.ifft2(spectrum * np.fft.fft2(rng.normal(size=(n, n)))).real
    n_min, n_max = 1.0 / (n * res), 1.0 / (2 * res)
    if abs(waviness - 1.0) < 1e-9:
        band = np.log(n_max / n_min)
    else:
        band = (n_max ** (1 - waviness) - n_min ** (1 - waviness)) / (1 - waviness)
    sigma = np.sqrt(gd_n0 * N0 ** waviness * band)
    return field * (sigma / field.std())


def _bilinear_wrap(tile: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    n = tile.shape[0]
    u0, v0 = np.floor(u), np.floor(v)
    fu, fv = u - u0, v - v0
    i0, j0 = v0.astype(np.int64) % n, u0.astype(np.int64) % n
    i1, j1 = (i0 + 1) % n, (j0 + 1) % n
    return ((tile[i0, j0] * (1 - fu) + tile[i0, j1] * fu) * (1 - fv)
            + (tile[i1, j0] * (1 - fu) + tile[i1, j1] * fu) * fv)


def _hash01(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """A repeatable pseudo-random number in [0, 1) per integer pair."""
    h = (a.astype(np.int64) * 73856093) ^ (b.astype(np.int64) * 19349663)
    return (h % 1000003) / 1000003.0
