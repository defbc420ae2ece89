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
  contrast, wider and deeper joints with bigger chamfers, and more lippage
  between stones.
- **concrete** sidewalk slabs ``slab_length`` (m, 1.5) with tooled joints; ``wear``
  lets the slabs fault (one edge higher than the next) and widens the joints.
- **asphalt** ``wear``: 0 is a new road; worn asphalt has a block pattern of cracks
  (closer, wider, deeper and faulted as it wears) drawn where they are.
- **cobbles**: granite setts ``sett_size`` (m, 0.1) square with ``joint_width``
  (1–2 cm) recessed joints, domed tops and a per-sett height; drawn sett by sett.
- **mulch**: wood-chip mulch, deformable: a wheel sinks several centimetres,
  rolling resistance is high (effort) and the loose chips damp the jolts; the
  surface is long-wavelength, so the cost is sway and time, not vibration.  A
  lidar sees the loose chips as a scatter of a couple of centimetres.
- **tactile** truncated domes as built to ADA 2010 §705.1: height 5.1 mm, base
  diameter ``dome_base`` (23–36 mm), top 60 % of the base, centre spacing
  ``dome_spacing`` (41–61 mm); drawn where they stand.
- **curb**, **ramp**: smooth; curbs and ramps carry an ``elevation`` (a ramp rises
  linearly to ``elevation_to`` along ``ramp_axis``).  A ramp's foot has a lip
  ``lip`` (m) above the ground it meets: ``lip_vertical`` of it a vertical face, the
  rest bevelled 1:2 (ADA 2010 §303: ≤ 6 mm vertical, ≤ 13 mm bevelled, the default).

Roughness follows ISO 8608: a random surface whose profiles have the
displacement PSD Gd(n) = Gd(n0)·(n/n0)^-w, n0 = 0.1 cycles/m, synthesised on a
periodic 5.12 m tile at 1 cm.  ``gd_n0`` (m³) or ``iso_class`` overrides a
class's default.  Joints, cracks and sett edges are the discrete impacts real
ground gives; they are exact functions of the position, not sampled on the tile.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
from pydantic import Field

from shared.config import Section

CLASSES = ("asphalt", "concrete", "pavers", "cobbles", "tactile", "gravel", "grass", "mulch",
           "curb", "ramp")
#: grounds kept out of every training drive: how the stack meets ground it has never seen
UNSEEN = ("cobbles", "mulch")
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
    wear: float | None = Field(default=None, ge=0, le=1,
                               description="0 new .. 1 worn: pavers 0.2, concrete 0.2, asphalt 0")
    slab_length: float = Field(default=1.5, ge=0.5, le=4.0, description="m, concrete slabs")
    sett_size: float = Field(default=0.10, ge=0.05, le=0.25, description="m, cobble setts")
    joint_width: float = Field(default=0.015, ge=0.005, le=0.04, description="m, between setts")
    lip: float = Field(default=0.013, ge=0, le=0.05, description="m, a ramp foot's lip")
    lip_vertical: float = Field(default=0.006, ge=0, le=0.05,
                                description="m of the lip that is a vertical face")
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
        self.wear = p.wear if p.wear is not None else (0.0 if p.terrain == "asphalt" else 0.2)
        d = _defaults(p, self.wear)
        self.gd_n0 = p.gd_n0 or (ISO_8608[p.iso_class] if p.iso_class else d["gd_n0"])
        self.waviness = p.waviness or d["waviness"]
        self.sinkage = d["sinkage"] if p.sinkage is None else p.sinkage
        self.rolling_resistance = (d["rolling_resistance"] if p.rolling_resistance is None
                                   else p.rolling_resistance)
        self.damping_scale = p.damping_scale or d["damping_scale"]
        self.texture_scale = p.texture_scale or d["texture_scale"]
        self.tint = np.array(p.tint or d["tint"], dtype=np.float32)
        self.contrast = d["contrast"] if p.contrast is None else p.contrast
        self.tile = _periodic(random_surface(rng, self.gd_n0, self.waviness))
        # soft spots: a smooth field of unit spread that scales the sinkage from place to place
        soft = random_surface(rng, 1.0, 3.0)
        self._soft = _periodic(soft / soft.std())
        self.blocks = _blocks(self.kind, p, self.wear)
        self._texture = self._make_texture(rng)

    # --- feel -----------------------------------------------------------------------------

    def canopy(self, x: np.ndarray, rng) -> np.ndarray:
        """Height above the soil of lidar returns on this ground (0 where it is bare): a
        return hits the canopy near the top with probability rising with the height, else
        it goes through to near the soil."""
        n = np.size(x)
        if self.kind == "mulch":           # loose chips above the level a wheel sinks to
            return self.sinkage * rng.random(n)
        if self.kind != "grass":
            return np.zeros(np.shape(x))
        h = self.p.grass_height
        top = rng.random(n) < min(1.0, h / CANOPY_FULL)
        depth = np.where(top, np.clip(rng.normal(0.8, 0.12, n), 0, 1),
                         np.clip(rng.normal(0.15, 0.1, n), 0, 1))
        return h * depth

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
        if kind == "mulch":
            return _wood_chips(rng, n, self.texture_scale)
        # asphalt, concrete, cobbles, curb, ramp: band-limited noise (grain), asphalt with
        # bright aggregate, granite with a coarser speckle
        noise = cv2.GaussianBlur(rng.normal(0, 1, (n, n)).astype(np.float32), (0, 0), 1.2)
        tex = 0.5 + 0.12 * noise / noise.std()
        if kind == "asphalt":
            speckle = rng.random((n, n)) < 0.02
            tex[speckle] += 0.35
        if kind == "cobbles":
            tex += 0.08 * (rng.random((n, n)) < 0.05) - 0.06 * (rng.random((n, n)) < 0.05)
        if kind == "ramp":
            tex += 0.08 * (np.mod(np.arange(n), 32) < 3)[:, None]   # grooves across the ramp
        if self.blocks is not None:
            tex += self._block_shading(n)
        return tex.astype(np.float32)

    def _block_shading(self, n: int) -> np.ndarray:
        """The blocks as the camera sees them, from the same heights the wheels ride: joints
        and cracks dark (dirt, shadow), chamfers shaded, each block's tone from its height."""
        b = self.blocks
        assert b is not None
        g = (np.arange(n) + 0.5) * (self.texture_scale / n)
        h = b.height(g[None, :], g[:, None])               # rows y, cols x
        joint = np.clip(-h / max(b.depth, 1e-3), 0.0, 1.0)
        tone = np.clip(h / max(b.lift + b.crown, 1e-3), -0.5, 1.0)
        return (0.08 * tone - 0.35 * joint).astype(np.float32)

    def texture(self, res: float) -> np.ndarray:
        """The RGB tile (uint8) at ``res`` metres per pixel."""
        px = max(4, int(round(self.texture_scale / res)))
        g = cv2.resize(self._texture, (px, px), interpolation=cv2.INTER_AREA)
        g = 0.5 + (g - g.mean()) * self.contrast
        rgb = g[..., None] * 2.0 * self.tint[None, None, :]
        return np.clip(rgb, 0, 255).astype(np.uint8)


def _defaults(p: TerrainParams, wear: float) -> dict:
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
    if k == "mulch":
        # wood chips: a soft, uneven bed that swallows short bumps; 3 cm of sinkage and a
        # rolling resistance near the top of what users report for chips (effort, time)
        return dict(gd_n0=600e-6, waviness=2.8, sinkage=0.03, rolling_resistance=0.14,
                    damping_scale=1.0, texture_scale=1.0, tint=(125, 84, 52), contrast=1.1)
    if k == "pavers":
        return dict(gd_n0=16e-6, waviness=2.0, sinkage=0.0, rolling_resistance=0.015,
                    damping_scale=1.0, texture_scale=1.0,
                    tint=(160 - 40 * wear, 90 + 20 * wear, 75 + 30 * wear),
                    contrast=1.1 - 0.6 * wear)
    if k == "cobbles":
        return dict(gd_n0=16e-6, waviness=2.0, sinkage=0.0, rolling_resistance=0.02,
                    damping_scale=1.0, texture_scale=8 * p.sett_size, tint=(138, 136, 134),
                    contrast=1.1)
    if k == "concrete":
        return dict(gd_n0=8e-6, waviness=2.0, sinkage=0.0, rolling_resistance=0.012,
                    damping_scale=1.0, texture_scale=p.slab_length,
                    tint=(182 - 30 * wear, 180 - 30 * wear, 172 - 30 * wear), contrast=0.7)
    if k == "tactile":
        return dict(gd_n0=8e-6, waviness=2.0, sinkage=0.0, rolling_resistance=0.02,
                    damping_scale=1.0, texture_scale=8 * p.dome_spacing, tint=(215, 185, 45),
                    contrast=1.0)
    if k == "asphalt":      # ISO 8608 class A new, ravelling towards class B as it wears
        return dict(gd_n0=ISO_8608["A"] * (ISO_8608["B"] / ISO_8608["A"]) ** wear, waviness=2.0,
                    sinkage=0.0, rolling_resistance=0.012,
                    damping_scale=1.0, texture_scale=2 * _crack_spacing(wear) if wear else 0.6,
                    tint=(78, 78, 82), contrast=1.0)
    return dict(gd_n0=8e-6, waviness=2.0, sinkage=0.0, rolling_resistance=0.012,     # curb, ramp
                damping_scale=1.0, texture_scale=1.0, tint=(165, 163, 158), contrast=0.8)


@dataclass(frozen=True)
class Blocks:
    """Ground laid in blocks (pavers, slabs, setts, or the cells between cracks), exactly.

    Blocks of ``size_x`` x ``size_y`` m; odd columns shifted by ``bond`` of a block along
    y (0.5: running bond).  A joint ``joint`` m wide lies on the low side of each block
    along x and y, filled to ``depth`` below the tops; each block's edges have a 45°
    ``chamfer``; each block stands at its own height, uniform over ``lift`` m (lippage,
    faulting), with a domed top ``crown`` m high at its centre."""

    size_x: float
    size_y: float
    joint: float
    depth: float
    chamfer: float
    lift: float
    bond: float = 0.5
    crown: float = 0.0

    def row(self) -> np.ndarray:
        """The fields as ``services.sim.ground`` takes them (the bond in metres)."""
        return np.array([self.size_x, self.size_y, self.joint, self.depth, self.chamfer,
                         self.lift, self.bond * self.size_y, self.crown])

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The blocks' height (m) at world points (``ground.block_height``)."""
        from services.sim import ground

        return ground.at_points(ground.block_heights, self.row()[None, :], x, y)


def _crack_spacing(wear: float) -> float:
    """m between the cracks of asphalt at ``wear`` (block cracking closes up as it ages)."""
    return round(1.2 + 6.0 * (1.0 - wear), 2)


def _blocks(kind: str, p: TerrainParams, wear: float) -> Blocks | None:
    """The laid (or cracked) pattern of a ground, its joints growing with ``wear``."""
    if kind == "pavers":         # running-bond pavers 73 x 250 mm
        return Blocks(0.073, 0.25, joint=0.005 + 0.004 * wear, depth=0.002 + 0.006 * wear,
                      chamfer=0.002 + 0.003 * wear, lift=0.0008 + 0.003 * wear)
    if kind == "concrete":       # sidewalk slabs with tooled joints; worn slabs fault
        return Blocks(p.slab_length, p.slab_length, joint=0.006 + 0.006 * wear, depth=0.008,
                      chamfer=0.004, lift=0.002 + 0.012 * wear, bond=0.0)
    if kind == "cobbles":        # granite setts, domed, with recessed joints
        return Blocks(p.sett_size, p.sett_size, joint=p.joint_width, depth=0.006 + 0.006 * wear,
                      chamfer=0.006, lift=0.004 + 0.004 * wear, crown=0.004)
    if kind == "asphalt" and wear > 0:    # block cracking, ravelled and faulted with age
        spacing = _crack_spacing(wear)
        return Blocks(spacing, spacing, joint=0.003 + 0.012 * wear, depth=0.004 + 0.012 * wear,
                      chamfer=0.002 + 0.008 * wear, lift=0.006 * wear)
    return None


def _wood_chips(rng, n: int, tile_m: float) -> np.ndarray:
    """A tile of wood-chip mulch: many small elongated chips, light and dark, on dark soil."""
    tex = np.full((n, n), 0.3, np.float32)
    px = n / tile_m
    for _ in range(int(2.5 * tile_m * tile_m / (0.02 * 0.008))):   # ~2.5 layers of chips
        length = rng.uniform(0.01, 0.04) * px
        width = rng.uniform(0.004, 0.01) * px
        cx, cy = rng.uniform(0, n, 2)
        cv2.ellipse(tex, (int(cx), int(cy)), (max(1, int(length / 2)), max(1, int(width / 2))),
                    float(rng.uniform(0, 180)), 0, 360, float(rng.uniform(0.35, 0.8)), -1)
    return cv2.GaussianBlur(tex, (0, 0), 0.6)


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


def _periodic(tile: np.ndarray) -> np.ndarray:
    """A periodic n x n tile as float32 with its first row and column repeated after its
    last: what ``ground.sample`` samples."""
    return np.pad(tile.astype(np.float32), ((0, 1), (0, 1)), mode="wrap")
