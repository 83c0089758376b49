"""Class ids and names, defined once for every package.

Masks store class ids as ``uint8``; names are what configs, checkpoints and reports show.

* Crop rows (Bakken et al. 2021, Sec. III-B): 0 background (ignored in training), 1 crop,
  2 lane. The simulator's renderings, the automatic labels, guidance and the CNN share them.
* Greenhouse objects (Matsuzaki et al. 2018, Sec. IV-C): SegNet's classes reduced to building
  (structure), tree (plants) and pavement (the floor); rendered ids are 1, 2, 3 (0 is sky /
  nothing), map labels are 0, 1, 2 (the index in :data:`GREENHOUSE_CLASSES`).
* Stalk plots (Baweja et al. 2017): 0 background (soil, sky), 1 stalk, 2 leaf (blades and
  the sheaths wrapping the stalk), 3 tiller (a thin side shoot at the base: not a stalk to
  count, the paper's Sec. 4.2 counting trouble).
"""

from __future__ import annotations

BACKGROUND, CROP, LANE = 0, 1, 2
CROP_ROW_CLASSES: tuple[str, ...] = ("background", "crop", "lane")
NUM_CROP_ROW_CLASSES = len(CROP_ROW_CLASSES)

GREENHOUSE_CLASSES: tuple[str, ...] = ("building", "tree", "pavement")
#: Pixel class ids of a greenhouse rendering (0: nothing hit).
GREENHOUSE_CLASS_IDS: dict[str, int] = {name: i + 1 for i, name in enumerate(GREENHOUSE_CLASSES)}

STALK_CLASSES: tuple[str, ...] = ("background", "stalk", "leaf", "tiller")
STALK, LEAF, TILLER = 1, 2, 3

__all__ = ["BACKGROUND", "CROP", "LANE", "CROP_ROW_CLASSES", "NUM_CROP_ROW_CLASSES", "GREENHOUSE_CLASSES",
           "GREENHOUSE_CLASS_IDS", "STALK_CLASSES", "STALK", "LEAF", "TILLER"]
