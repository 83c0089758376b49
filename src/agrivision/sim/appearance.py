"""Appearance realism and domain randomisation for the field simulator.

A network trained on flat-coloured polygons learns nothing that holds in a real field: it has
never seen straw fibres, soil clods and stones, leaves whose colour varies over the blade, a
white balance that is off, JPEG blocks or a vignetted corner. This module adds them, each
drawn from a seeded range (domain randomisation, Tobin et al. 2017), without touching the
geometry: class, instance and strip masks and depth come from the same rays and stay exact.

* :class:`SurfaceTexture` is a per-pixel shader the :class:`~agrivision.sim.render.Renderer`
  applies to the albedo at each ray's hit point: solid (3-D) value noise in field coordinates,
  so a texture sticks to the ground as the robot moves. Soil gets clods (fractal noise) and
  stones (sparse bright cells), straw gets fibres (noise stretched along a few directions) and
  gaps where soil shows through, leaves get venation (ridged noise) and colour variation over
  the blade. Each material group also gets a brightness and a saturation (colour towards grey:
  brown soil to grey, yellow straw to pale).
* :class:`AppearanceRanges` holds a uniform range per parameter: per episode (sun direction,
  texture strengths; a new sun means a new shadow map) and per frame (sun and sky
  irradiance, exposure, white balance, noise, blur, vignetting, JPEG quality, material colours).
  :func:`draw_episode_appearance` and :func:`draw_frame_appearance` draw one value from each.
  A range of zero width at today's value gives today's images: every effect at its identity
  value is skipped, not applied as a no-op that could round differently.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, field_validator

from agrivision.errors import ConfigError
from agrivision.sim.render import MATERIALS, SKY_MATERIAL, Lighting, SensorModel

FloatRange = tuple[float, float]

#: Material groups a texture treats alike (codes of :data:`~agrivision.sim.render.MATERIALS`).
SOIL_MATERIALS = (MATERIALS["soil"],)
STRAW_MATERIALS = (MATERIALS["straw"], MATERIALS["dead"])
LEAF_MATERIALS = (MATERIALS["plant"], MATERIALS["weed"], MATERIALS["offshoot"])
#: Cell sizes (m) of the solid noise: soil clods, stones, straw fibres (along, across), straw
#: gaps, leaf venation and leaf colour patches. Chosen so that at 1-3 m from a 640x480 camera
#: each feature spans a few pixels (a clod 2-6 px, a fibre 1 px across and 10-30 px along).
CLOD_CELL_M = 0.035
STONE_CELL_M = 0.012
FIBRE_ALONG_M = 0.09
FIBRE_ACROSS_M = 0.0035
STRAW_GAP_CELL_M = 0.35
VEIN_CELL_M = 0.012
LEAF_PATCH_CELL_M = 0.04
#: Octaves of fractal noise (each half the cell, half the weight).
FRACTAL_OCTAVES = 3
#: Directions of the straw fibre layers (rad): straw lies in every direction.
FIBRE_DIRECTIONS = (0.3, 1.35, 2.4)
#: Linear albedo of stones (light grey, as the flints of CRDLD's sugar-beet field).
STONE_RGB = (0.55, 0.53, 0.50)
#: Albedo factor where soil shows through a straw gap.
STRAW_GAP_DARKENING = 0.45
#: Hash multipliers of the lattice noise (large odd primes; any fixed values would do).
_HASH = (np.uint32(73856093), np.uint32(19349663), np.uint32(83492791), np.uint32(2654435761))
_LUMA_RGB = np.array([0.2126, 0.7152, 0.0722], np.float32)


# ----------------------------------------------------------------------------- noise
def _lattice_random(ix: NDArray[np.int64], iy: NDArray[np.int64], iz: NDArray[np.int64],
                    seed: int) -> NDArray[np.float32]:
    """Deterministic values in [0, 1) at integer lattice points (no generator state)."""
    h = (ix.astype(np.uint32) * _HASH[0]) ^ (iy.astype(np.uint32) * _HASH[1]) \
        ^ (iz.astype(np.uint32) * _HASH[2]) ^ np.uint32((seed * int(_HASH[3])) & 0xFFFFFFFF)
    h ^= h >> np.uint32(13)
    h *= _HASH[3]
    h ^= h >> np.uint32(16)
    return (h >> np.uint32(8)).astype(np.float32) / np.float32(1 << 24)


def value_noise(points: NDArray[np.floating], cell_m: float | NDArray[np.floating],
                seed: int) -> NDArray[np.float32]:
    """Solid value noise: ``(N,)`` values in [0, 1) at ``(N, 3)`` points (m).

    Random values on a lattice of ``cell_m`` (a scalar or ``(3,)`` per-axis cells), blended
    trilinearly with smoothstep weights: continuous, with features about one cell across.
    """
    q = np.asarray(points, np.float32) / np.asarray(cell_m, np.float32)
    base = np.floor(q)
    f = q - base
    w = f * f * (3.0 - 2.0 * f)
    i = base.astype(np.int64)
    out: NDArray[np.float32] = np.zeros(len(q), np.float32)
    for dx in (0, 1):
        wx = w[:, 0] if dx else 1.0 - w[:, 0]
        for dy in (0, 1):
            wy = w[:, 1] if dy else 1.0 - w[:, 1]
            for dz in (0, 1):
                wz = w[:, 2] if dz else 1.0 - w[:, 2]
                corner = _lattice_random(i[:, 0] + dx, i[:, 1] + dy, i[:, 2] + dz, seed)
                out += (wx * wy * wz * corner).astype(np.float32)
    return out


def fractal_noise(points: NDArray[np.floating], cell_m: float, seed: int,
                  octaves: int = FRACTAL_OCTAVES) -> NDArray[np.float32]:
    """``(N,)`` fractal value noise, zero mean, roughly in [-1, 1]: ``octaves`` layers of
    :func:`value_noise`, each half the cell and half the weight of the one before."""
    total = np.zeros(len(points), np.float32)
    weight_sum = 0.0
    for k in range(octaves):
        weight = 0.5 ** k
        total += np.float32(weight) * (2.0 * value_noise(points, cell_m / 2 ** k, seed + k) - 1.0)
        weight_sum += weight
    return total / np.float32(weight_sum)


def ridged_noise(points: NDArray[np.floating], cell_m: float, seed: int) -> NDArray[np.float32]:
    """``(N,)`` ridges in [0, 1]: 1 on the zero crossings of fractal noise, a network of thin
    lines like leaf veins."""
    return np.clip(1.0 - 4.0 * np.abs(fractal_noise(points, cell_m, seed, octaves=2)), 0.0, 1.0)


def fibre_noise(points: NDArray[np.floating], seed: int) -> NDArray[np.float32]:
    """``(N,)`` straw fibres in [0, 1): the brightest of a few layers of value noise stretched
    :data:`FIBRE_ALONG_M` along and :data:`FIBRE_ACROSS_M` across a direction."""
    p = np.asarray(points, np.float32)
    out = np.zeros(len(p), np.float32)
    cells = np.array([FIBRE_ALONG_M, FIBRE_ACROSS_M, FIBRE_ALONG_M], np.float32)
    for k, angle in enumerate(FIBRE_DIRECTIONS):
        c, s = np.float32(np.cos(angle)), np.float32(np.sin(angle))
        rotated = np.column_stack([c * p[:, 0] + s * p[:, 1], -s * p[:, 0] + c * p[:, 1], p[:, 2]])
        out = np.maximum(out, value_noise(rotated, cells, seed + 17 * (k + 1)))
    return out


# ----------------------------------------------------------------------------- shader
def _saturate(rgb: NDArray[np.float32], saturation: float, brightness: float) -> NDArray[np.float32]:
    """``(N, 3)`` colours moved towards their luma by ``saturation`` (1 = unchanged, 0 = grey),
    then scaled by ``brightness``."""
    if saturation != 1.0:
        luma = (rgb @ _LUMA_RGB)[:, None]
        # Above 1 a channel below the luma could go negative: radiance never is.
        rgb = np.maximum(luma + np.float32(saturation) * (rgb - luma), 0.0)
    if brightness != 1.0:
        rgb = rgb * np.float32(brightness)
    return rgb


@dataclass(frozen=True)
class MaterialColour:
    """Brightness and saturation of one material group (1, 1 = the scene's albedo)."""

    brightness: float = 1.0
    saturation: float = 1.0

    @property
    def identity(self) -> bool:
        return self.brightness == 1.0 and self.saturation == 1.0


@dataclass(frozen=True)
class SurfaceTexture:
    """Per-pixel albedo shader: procedural textures and material colours.

    Attributes:
        seed: the noise seed (a field's texture is the same in every frame).
        soil_clods: contrast of the soil's clod texture (0 = flat).
        soil_stones: share of the soil covered by stones, in [0, 1).
        straw_fibres: contrast of the straw fibres (0 = flat).
        straw_gaps: share of the straw where soil shows through, in [0, 1).
        leaf_veins: brightness added along the vein network of leaves (0 = none).
        leaf_variation: contrast of colour patches over the blades (0 = flat).
        soil, straw, leaf: brightness and saturation of each material group.
    """

    seed: int = 0
    soil_clods: float = 0.0
    soil_stones: float = 0.0
    straw_fibres: float = 0.0
    straw_gaps: float = 0.0
    leaf_veins: float = 0.0
    leaf_variation: float = 0.0
    soil: MaterialColour = MaterialColour()
    straw: MaterialColour = MaterialColour()
    leaf: MaterialColour = MaterialColour()

    def __post_init__(self) -> None:
        for name in ("soil_clods", "straw_fibres", "leaf_veins", "leaf_variation"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"texture {name}: expected >= 0, got {getattr(self, name)}")
        for name in ("soil_stones", "straw_gaps"):
            if not 0 <= getattr(self, name) < 1:
                raise ConfigError(f"texture {name}: expected a share in [0, 1), got {getattr(self, name)}")

    @property
    def identity(self) -> bool:
        """True when shading changes nothing (the renderer then skips it)."""
        return (self.soil_clods == self.soil_stones == self.straw_fibres == self.straw_gaps
                == self.leaf_veins == self.leaf_variation == 0.0
                and self.soil.identity and self.straw.identity and self.leaf.identity)

    def shade(self, albedo: NDArray[np.float32], points: NDArray[np.float32],
              material: NDArray[np.uint8]) -> NDArray[np.float32]:
        """Textured ``(N, 4)`` RGB + NIR albedo from the scene's ``(N, 4)`` albedo at ``(N, 3)``
        field-frame hit points with ``(N,)`` material codes (sky pixels are left alone).

        Textures change brightness (RGB and NIR alike: a shadowed clod is dark in both bands);
        material colours change RGB only.
        """
        out = albedo.copy()
        groups = ((SOIL_MATERIALS, self._soil, self.soil), (STRAW_MATERIALS, self._straw, self.straw),
                  (LEAF_MATERIALS, self._leaf, self.leaf))
        for codes, texture, colour in groups:
            sel = np.flatnonzero(np.isin(material, codes) & (material != SKY_MATERIAL))
            if sel.size == 0:
                continue
            texture(out, sel, points[sel])
            if not colour.identity:
                out[sel, :3] = _saturate(out[sel, :3], colour.saturation, colour.brightness)
        return out

    def _soil(self, out: NDArray[np.float32], sel: NDArray[np.intp], p: NDArray[np.float32]) -> None:
        if self.soil_clods > 0:
            clods = fractal_noise(p, CLOD_CELL_M, self.seed)
            gain = np.maximum(1.0 + np.float32(self.soil_clods) * clods, 0.05)
            out[sel] *= gain[:, None]
        if self.soil_stones > 0:
            stone = value_noise(p, STONE_CELL_M, self.seed + 101) > 1.0 - self.soil_stones
            rows = sel[stone]
            shade = 0.8 + 0.4 * value_noise(p[stone], STONE_CELL_M / 3, self.seed + 103)
            out[rows, :3] = np.asarray(STONE_RGB, np.float32) * shade[:, None]

    def _straw(self, out: NDArray[np.float32], sel: NDArray[np.intp], p: NDArray[np.float32]) -> None:
        if self.straw_fibres > 0:
            fibres = fibre_noise(p, self.seed + 211)
            gain = np.maximum(1.0 + np.float32(self.straw_fibres) * (2.0 * fibres - 1.2), 0.05)
            out[sel] *= gain[:, None]
        if self.straw_gaps > 0:
            gap = value_noise(p, STRAW_GAP_CELL_M, self.seed + 223) > 1.0 - self.straw_gaps
            out[sel[gap]] *= np.float32(STRAW_GAP_DARKENING)

    def _leaf(self, out: NDArray[np.float32], sel: NDArray[np.intp], p: NDArray[np.float32]) -> None:
        if self.leaf_variation > 0:
            # Independent patches per channel shift the hue (yellower / bluer green), not only
            # the brightness.
            for channel in range(3):
                n = fractal_noise(p, LEAF_PATCH_CELL_M, self.seed + 307 + channel, octaves=2)
                out[sel, channel] *= np.maximum(1.0 + np.float32(self.leaf_variation) * n, 0.05)
        if self.leaf_veins > 0:
            veins = ridged_noise(p, VEIN_CELL_M, self.seed + 331)
            out[sel] *= (1.0 + np.float32(self.leaf_veins) * veins)[:, None]


# ----------------------------------------------------------------------------- ranges
def _check_range(name: str, value: FloatRange | None, lo: float | None = None,
                 hi: float | None = None) -> FloatRange | None:
    if value is None:
        return None
    a, b = float(value[0]), float(value[1])
    if not a <= b:
        raise ValueError(f"{name}: expected (low, high) with low <= high, got {value}")
    if (lo is not None and a < lo) or (hi is not None and b > hi):
        raise ValueError(f"{name}: expected values in [{lo}, {hi}], got {value}")
    return a, b


#: Valid bounds of each range (None = unbounded on that side).
_BOUNDS: dict[str, tuple[float | None, float | None]] = {
    "sun_elevation_deg": (1.0, 90.0), "sun_azimuth_deg": (None, None), "sun": (0.0, None),
    "ambient": (0.0, None), "sky_brightness": (0.0, None), "exposure": (0.01, None),
    "white_balance_red": (0.1, 10.0), "white_balance_blue": (0.1, 10.0), "noise_sigma": (0.0, None),
    "blur_sigma_px": (0.0, None), "vignetting": (0.0, 1.0), "jpeg_quality": (0.0, 100.0),
    "soil_clods": (0.0, None), "soil_stones": (0.0, 0.99), "straw_fibres": (0.0, None),
    "straw_gaps": (0.0, 0.99), "leaf_veins": (0.0, None), "leaf_variation": (0.0, None),
    "soil_brightness": (0.0, None), "soil_saturation": (0.0, None),
    "straw_brightness": (0.0, None), "straw_saturation": (0.0, None),
    "leaf_brightness": (0.0, None), "leaf_saturation": (0.0, None),
}


class AppearanceRanges(BaseModel):
    """Uniform ``(low, high)`` ranges of the randomised appearance; None keeps the preset's value
    (lighting, sensor) or the identity (textures, colours). A range ``(v, v)`` always gives v.

    Per episode: the sun direction (a shadow map is cast per sun) and texture strengths. Per
    frame: irradiance, camera effects and material colours (light and camera change from frame
    to frame in a real drive too: clouds, auto exposure).
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    # per episode
    sun_elevation_deg: FloatRange | None = Field(None, description="sun height (deg)")
    sun_azimuth_deg: FloatRange | None = Field(None, description="sun direction (deg CCW from the rows)")
    soil_clods: FloatRange | None = Field(None, description="contrast of soil clods")
    soil_stones: FloatRange | None = Field(None, description="share of soil covered by stones")
    straw_fibres: FloatRange | None = Field(None, description="contrast of straw fibres")
    straw_gaps: FloatRange | None = Field(None, description="share of straw with soil showing")
    leaf_veins: FloatRange | None = Field(None, description="brightness of the leaf veins")
    leaf_variation: FloatRange | None = Field(None, description="colour patches over the blades")
    # per frame
    sun: FloatRange | None = Field(None, description="direct sun irradiance (overcast: low)")
    ambient: FloatRange | None = Field(None, description="sky irradiance (overcast: high)")
    sky_brightness: FloatRange | None = Field(None, description="gain on the sky's radiance")
    exposure: FloatRange | None = Field(None, description="camera gain")
    white_balance_red: FloatRange | None = Field(None, description="red gain against green")
    white_balance_blue: FloatRange | None = Field(None, description="blue gain against green")
    noise_sigma: FloatRange | None = Field(None, description="sensor noise (grey levels)")
    blur_sigma_px: FloatRange | None = Field(None, description="defocus / motion blur (px)")
    vignetting: FloatRange | None = Field(None, description="brightness lost in the corners")
    jpeg_quality: FloatRange | None = Field(None, description="JPEG quality (0 = no JPEG)")
    soil_brightness: FloatRange | None = None
    soil_saturation: FloatRange | None = Field(None, description="0 = grey soil, 1 = the scene's")
    straw_brightness: FloatRange | None = None
    straw_saturation: FloatRange | None = None
    leaf_brightness: FloatRange | None = None
    leaf_saturation: FloatRange | None = None

    @field_validator("*")
    @classmethod
    def _valid_range(cls, value: FloatRange | None, info: object) -> FloatRange | None:
        name = getattr(info, "field_name", "range")
        lo, hi = _BOUNDS.get(name, (None, None))
        return _check_range(name, value, lo, hi)


@dataclass(frozen=True)
class EpisodeAppearance:
    """One episode's draw: its sun direction and texture strengths."""

    lighting: Lighting
    texture: SurfaceTexture


@dataclass(frozen=True)
class FrameAppearance:
    """One frame's draw: light, camera and the episode's texture with this frame's colours."""

    lighting: Lighting
    sensor: SensorModel
    texture: SurfaceTexture | None


def _draw(rng: np.random.Generator, value: FloatRange | None, default: float) -> float:
    """A uniform draw from ``value`` (one draw even for a zero-width range, so the stream of
    draws does not depend on the widths), or ``default`` without a range."""
    if value is None:
        return default
    return float(rng.uniform(value[0], value[1]))  # low + 0 * u is exactly low


def draw_episode_appearance(ranges: AppearanceRanges, lighting: Lighting, rng: np.random.Generator,
                            texture_seed: int) -> EpisodeAppearance:
    """The per-episode part of ``ranges``: sun direction on top of ``lighting`` (the preset's)
    and texture strengths; ``texture_seed`` seeds the solid noise."""
    lit = replace(lighting,
                  sun_elevation_deg=_draw(rng, ranges.sun_elevation_deg, lighting.sun_elevation_deg),
                  sun_azimuth_deg=_draw(rng, ranges.sun_azimuth_deg, lighting.sun_azimuth_deg))
    texture = SurfaceTexture(
        seed=int(texture_seed),
        soil_clods=_draw(rng, ranges.soil_clods, 0.0), soil_stones=_draw(rng, ranges.soil_stones, 0.0),
        straw_fibres=_draw(rng, ranges.straw_fibres, 0.0), straw_gaps=_draw(rng, ranges.straw_gaps, 0.0),
        leaf_veins=_draw(rng, ranges.leaf_veins, 0.0), leaf_variation=_draw(rng, ranges.leaf_variation, 0.0))
    return EpisodeAppearance(lit, texture)


def draw_frame_appearance(ranges: AppearanceRanges, episode: EpisodeAppearance, sensor: SensorModel,
                          rng: np.random.Generator) -> FrameAppearance:
    """The per-frame part of ``ranges`` on top of the episode's draw and ``sensor`` (the
    preset's camera)."""
    base = episode.lighting
    sky = _draw(rng, ranges.sky_brightness, 1.0)
    lighting = replace(base, sun=_draw(rng, ranges.sun, base.sun),
                       ambient=_draw(rng, ranges.ambient, base.ambient),
                       sky_rgb=base.sky_rgb if sky == 1.0 else (base.sky_rgb[0] * sky, base.sky_rgb[1] * sky,
                                                                base.sky_rgb[2] * sky),
                       sky_nir=base.sky_nir if sky == 1.0 else base.sky_nir * sky)
    cam = replace(
        sensor, exposure=_draw(rng, ranges.exposure, sensor.exposure),
        white_balance=(_draw(rng, ranges.white_balance_red, sensor.white_balance[0]), sensor.white_balance[1],
                       _draw(rng, ranges.white_balance_blue, sensor.white_balance[2])),
        noise_sigma=_draw(rng, ranges.noise_sigma, sensor.noise_sigma),
        blur_sigma_px=_draw(rng, ranges.blur_sigma_px, sensor.blur_sigma_px),
        vignetting=_draw(rng, ranges.vignetting, sensor.vignetting),
        jpeg_quality=int(round(_draw(rng, ranges.jpeg_quality, sensor.jpeg_quality))))
    def colour(brightness: FloatRange | None, saturation: FloatRange | None) -> MaterialColour:
        return MaterialColour(_draw(rng, brightness, 1.0), _draw(rng, saturation, 1.0))

    texture = replace(episode.texture, soil=colour(ranges.soil_brightness, ranges.soil_saturation),
                      straw=colour(ranges.straw_brightness, ranges.straw_saturation),
                      leaf=colour(ranges.leaf_brightness, ranges.leaf_saturation))
    return FrameAppearance(lighting, cam, None if texture.identity else texture)


__all__ = ["AppearanceRanges", "EpisodeAppearance", "FrameAppearance", "MaterialColour", "SurfaceTexture",
           "draw_episode_appearance", "draw_frame_appearance", "fibre_noise", "fractal_noise",
           "ridged_noise", "value_noise"]
