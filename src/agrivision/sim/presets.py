"""Named simulation presets: a field, its light and the drive (``agrivision sim presets``).

Strawberry presets follow Bakken et al. 2021 (raised beds, 1.25 m lane spacing, appearance
cases of its Fig. 2); carrot / onion / radish / unstructured follow Halmetschlager et al.
2014's Table 1 row structures with weeds and dead plants near the ground; ``sugar-beet``
(young beet on stony soil, as CRDLD's fields, de Silva et al. 2023) and ``maize`` (young maize
in straw residue, as Yang et al. 2023's photos) are the two other real crops agrivision is
measured on. Every value not named here is the FieldSpec default.

The strawberry, sugar-beet and maize presets carry :class:`AppearanceRanges` for domain
randomisation (``agrivision sim field --randomise-appearance``): textures, light and camera
effects drawn per episode and frame (:mod:`agrivision.sim.appearance`).
"""

from __future__ import annotations

from dataclasses import dataclass
from dataclasses import field as dataclass_field
from typing import Literal

from agrivision.errors import ConfigError
from agrivision.sim.appearance import AppearanceRanges
from agrivision.sim.field import FieldSpec
from agrivision.sim.render import Lighting, SensorModel

DriveMode = Literal["straight", "slalom"]

_STRAWBERRY = dict(crop="strawberry", rows=7, lane_spacing_m=1.25, crop_width_m=0.60,
                   bed_height_m=0.15, plant_size_m=0.50, plant_spacing_m=0.25,
                   plant_height_m=0.22, leaves_per_plant=90, lane_cover="straw")
_SUGAR_BEET = dict(crop="sugarbeet", rows=9, lane_spacing_m=0.50, crop_width_m=0.20, bed_height_m=0.0,
                   plant_spacing_m=0.18, plant_size_m=0.32, plant_height_m=0.16, leaves_per_plant=10,
                   gap_probability=0.05, weed_density_per_m2=2.0, leaf_fold=0.3, leaf_droop=0.25)
_MAIZE = dict(crop="maize", rows=11, lane_spacing_m=0.60, crop_width_m=0.16, bed_height_m=0.0,
              plant_spacing_m=0.25, plant_size_m=0.40, plant_height_m=0.30, leaves_per_plant=6,
              gap_probability=0.05, lane_cover="straw", straw_on_rows=True, lane_cover_density_per_m2=250.0,
              leaf_fold=0.3, leaf_droop=0.45)
#: Seed 4 rows are flat (no raised beds), narrower and closer than strawberry beds.
_SEED4 = dict(rows=7, lane_spacing_m=0.50, crop_width_m=0.16, bed_height_m=0.0,
              weed_density_per_m2=6.0, dead_plant_density_per_m2=3.0, gap_probability=0.1)


@dataclass(frozen=True)
class Preset:
    """A named simulation case."""

    description: str
    field: FieldSpec
    drive: DriveMode = "straight"
    lighting: Lighting = dataclass_field(default_factory=Lighting)
    sensor: SensorModel = dataclass_field(default_factory=SensorModel)
    appearance: AppearanceRanges | None = None


#: Light and camera ranges shared by the outdoor presets: overcast to low or high sun, auto
#: exposure that is off by up to ~1.5 stops, white balance off by up to 25 %, sensor noise,
#: defocus / motion blur, vignetting, JPEG of a compressed image topic.
_OUTDOOR = dict(
    sun_elevation_deg=(12.0, 70.0), sun_azimuth_deg=(0.0, 360.0), sun=(0.15, 1.2), ambient=(0.2, 0.75),
    sky_brightness=(0.7, 1.5), exposure=(0.55, 1.7), white_balance_red=(0.8, 1.25),
    white_balance_blue=(0.75, 1.25), noise_sigma=(1.0, 6.0), blur_sigma_px=(0.0, 1.2),
    vignetting=(0.0, 0.4), jpeg_quality=(25.0, 95.0),
    leaf_veins=(0.1, 0.5), leaf_variation=(0.1, 0.45), leaf_brightness=(0.7, 1.5), leaf_saturation=(0.6, 1.3))
#: Strawberry (Bakken et al. 2021): brown bed soil, straw from yellow to pale grey-white.
STRAWBERRY_APPEARANCE = AppearanceRanges(
    **_OUTDOOR, soil_clods=(0.2, 0.8), soil_stones=(0.0, 0.08), straw_fibres=(0.3, 1.0),
    straw_gaps=(0.0, 0.25), soil_brightness=(0.6, 1.5), soil_saturation=(0.3, 1.2),
    straw_brightness=(0.8, 1.5), straw_saturation=(0.2, 1.1))
#: Sugar beet (CRDLD): light grey, stony soil, dry or wet.
SUGAR_BEET_APPEARANCE = AppearanceRanges(
    **_OUTDOOR, soil_clods=(0.3, 0.9), soil_stones=(0.02, 0.2), soil_brightness=(0.8, 2.2),
    soil_saturation=(0.0, 0.9))
#: Maize (Yang et al. 2023): straw residue over brown or grey soil.
MAIZE_APPEARANCE = AppearanceRanges(
    **_OUTDOOR, soil_clods=(0.2, 0.8), soil_stones=(0.0, 0.08), straw_fibres=(0.3, 1.0),
    straw_gaps=(0.0, 0.5), soil_brightness=(0.6, 1.8), soil_saturation=(0.2, 1.1),
    straw_brightness=(0.7, 1.5), straw_saturation=(0.2, 1.0))


PRESETS: dict[str, Preset] = {
    "strawberry-straight": Preset(
        "raised strawberry beds, straw lanes, straight centred drive (seed 1 Sec. IV-A)",
        FieldSpec(**_STRAWBERRY), appearance=STRAWBERRY_APPEARANCE),
    "strawberry-slalom": Preset(
        "as strawberry-straight, slalom drive across the bed (seed 1 Sec. IV-A)",
        FieldSpec(**_STRAWBERRY), drive="slalom", appearance=STRAWBERRY_APPEARANCE),
    "strawberry-autumn": Preset(
        "red autumn leaves, overcast light (seed 1 Fig. 2)",
        FieldSpec(**{**_STRAWBERRY, "autumn_share": 0.45}),
        lighting=Lighting(sun=0.35, ambient=0.6, shadows=True), appearance=STRAWBERRY_APPEARANCE),
    "strawberry-shadows": Preset(
        "low sun, strong shadows across the rows (seed 1 Fig. 2)",
        FieldSpec(**_STRAWBERRY),
        lighting=Lighting(sun_azimuth_deg=100.0, sun_elevation_deg=22.0, sun=1.1, ambient=0.18)),
    "strawberry-thin": Preset(
        "thin, small plants with gaps (seed 1 Fig. 2a)",
        FieldSpec(**{**_STRAWBERRY, "thin_plants": True, "gap_probability": 0.2})),
    "strawberry-offshoots": Preset(
        "lanes covered with green offshoots (seed 1 Fig. 2)",
        FieldSpec(**{**_STRAWBERRY, "lane_cover": "offshoots", "lane_cover_density_per_m2": 120.0})),
    "strawberry-hills": Preset(
        "curved rows on rolling terrain: the robot rolls and pitches (seed 1 failure case)",
        FieldSpec(**{**_STRAWBERRY, "curvature_amplitude_m": 1.0, "terrain_amplitude_m": 0.25,
                     "terrain_wavelength_m": 12.0})),
    "sugar-beet": Preset(
        "young sugar beet on light, stony soil, slalom drive (CRDLD's fields, de Silva et al. 2023)",
        FieldSpec(**_SUGAR_BEET), drive="slalom", appearance=SUGAR_BEET_APPEARANCE),
    "maize": Preset(
        "young maize rows in straw residue, slalom drive (Yang et al. 2023's photos)",
        FieldSpec(**_MAIZE), drive="slalom", appearance=MAIZE_APPEARANCE),
    "carrot": Preset(
        "dense, elongated carrot rows with weeds and dead plants (seed 4)",
        FieldSpec(**{**_SEED4, "crop": "carrot", "plant_spacing_m": 0.04, "plant_size_m": 0.15,
                     "plant_height_m": 0.15, "leaves_per_plant": 10})),
    "onion": Preset(
        "separated onion plants, upright blades (seed 4)",
        FieldSpec(**{**_SEED4, "crop": "onion", "plant_spacing_m": 0.15, "plant_size_m": 0.10,
                     "plant_height_m": 0.25, "leaves_per_plant": 7})),
    "radish": Preset(
        "separated radish rosettes (seed 4)",
        FieldSpec(**{**_SEED4, "crop": "radish", "plant_spacing_m": 0.12, "plant_size_m": 0.16,
                     "plant_height_m": 0.10, "leaves_per_plant": 8})),
    "unstructured": Preset(
        "unstructured rows: plants stray far from the line, one row missing (seed 4)",
        FieldSpec(**{**_SEED4, "crop": "unstructured", "plant_spacing_m": 0.10,
                     "plant_size_m": 0.14, "plant_height_m": 0.12, "leaves_per_plant": 8,
                     "missing_rows": (4,)})),
}


def get_preset(name: str) -> Preset:
    """The preset called ``name``; :class:`ConfigError` lists the known names otherwise."""
    try:
        return PRESETS[name]
    except KeyError as err:
        raise ConfigError(f"preset '{name}' unknown, expected one of: {', '.join(PRESETS)}") from err
