"""Shared test fixtures.

Real public data lives in ``../shared/datasets`` beside the checkout (or where
``AGRIVISION_DATASETS`` points). Tests that need it skip with a reason when it is absent;
nothing from it is ever copied into the repository.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]


def _datasets_root() -> Path:
    env = os.environ.get("AGRIVISION_DATASETS")
    return Path(env) if env else REPO_ROOT.parent / "shared" / "datasets"


@pytest.fixture(scope="session")
def shared_datasets() -> Path:
    """Root of the shared real datasets; skips the test when it is absent."""
    root = _datasets_root()
    if not root.is_dir():
        pytest.skip(f"shared datasets not found at {root} (set AGRIVISION_DATASETS)")
    return root


#: A tiny greenhouse drive (Matsuzaki et al. 2018) for the mapping tests: two 2 m aisles, 96 x 80 px,
#: a frame every 0.1 m: about 110 frames, a few seconds to render.
def _tiny_drive():  # imported lazily: most test modules do not need the simulator
    from agrivision.sim.greenhouse import GreenhouseSpec
    from agrivision.sim.greenhouse_drive import GreenhouseDriveSpec

    return GreenhouseDriveSpec(
        greenhouse=GreenhouseSpec(aisles=2, length_m=2.0, aisle_overhang=(0.1, 0.3), curtains_per_aisle=1,
                                  curtain_length_m=0.4, leaves_per_plant=40),
        image_size=(96, 80), speed_m_s=0.8, frame_rate_hz=8.0)


@pytest.fixture(scope="session")
def tiny_greenhouse(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An episode folder of the tiny greenhouse drive (seed 0), rendered once per session."""
    from agrivision.sim.greenhouse_drive import simulate_greenhouse

    out = tmp_path_factory.mktemp("greenhouse") / "drive"
    simulate_greenhouse(_tiny_drive(), out, seed=0)
    return out
