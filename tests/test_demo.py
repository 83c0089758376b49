"""The demo runs end to end and its bag round trip is exact."""

import numpy as np
import pytest

from agrivision.demo import run_demo
from agrivision.io.bags import BagReader
from agrivision.io.masks import read_image


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("demo")
    return tmp, list(run_demo(tmp / "demo", datasets=tmp / "no-datasets"))


def test_demo_runs_without_datasets(demo_run):
    tmp_path, lines = demo_run
    assert "image read back from the bag is identical: True" in lines
    assert (tmp_path / "demo" / "sim_strawberry_slalom" / "preview.png").is_file()
    assert (tmp_path / "demo" / "sim_strawberry_slalom" / "bag" / "metadata.yaml").is_file()
    grid = read_image(tmp_path / "demo" / "ground_grid.png")
    assert grid.shape == (480, 640, 3)
    # The grey frame gets grid (yellow) and strip (magenta) pixels, but only below the horizon.
    drawn = np.any(grid != 128, axis=-1)
    assert drawn[240:].mean() > 0.01 and not drawn[:100].any()
    with BagReader(tmp_path / "demo" / "bag") as bag:
        assert bag.message_count == 5
    assert (tmp_path / "demo" / "config.yaml").is_file()
    assert (tmp_path / "demo" / "seed1_guidance" / "fig7_traces.png").is_file()
    assert (tmp_path / "demo" / "seed1_label_quality" / "metrics.json").is_file()
    assert (tmp_path / "demo" / "seed4_crop_lines" / "metrics.json").is_file()
    assert (tmp_path / "demo" / "seed1_closed_loop" / "closed_loop.png").is_file()
    assert any("cross-track RMS" in line for line in lines)
    assert (tmp_path / "demo" / "seed2_semantic_map" / "metrics.json").is_file()
    assert (tmp_path / "demo" / "seed3_stalk_width" / "widths.csv").is_file()
    assert any("stalks measured" in line for line in lines)
    assert not (tmp_path / "demo" / "seed3_middlebury").exists()  # no datasets given


def test_demo_reproduces_seed1_findings(demo_run):
    """The demo's quick seed 1 runs: keys as the issue names them, and the paper's findings."""
    import json

    tmp_path, _ = demo_run
    table1 = json.loads((tmp_path / "demo" / "seed1_label_quality" / "metrics.json").read_text())
    for key in ("straight.with_gnss.miou", "straight.without_gnss.miou", "slalom.with_gnss.miou",
                "slalom.without_gnss.miou"):
        assert 0.0 <= table1[key] <= 1.0
    # With GNSS the slalom labels are as good as the straight ones (within 0.05 mIoU) ...
    assert abs(table1["slalom.with_gnss.miou"] - table1["straight.with_gnss.miou"]) < 0.05
    # ... and without GNSS the slalom drop of seed 1's Table I appears (0.79 -> 0.51 there).
    assert table1["slalom.without_gnss.miou"] < table1["slalom.with_gnss.miou"] - 0.2
    table3 = json.loads((tmp_path / "demo" / "seed1_guidance" / "metrics.json").read_text())
    # Guidance on truth masks: within the goals (0.5 deg, 1 cm) on the quick drive.
    assert table3["gt_masks.yaw_mae_deg"] < 0.5 and table3["gt_masks.lateral_mae_m"] < 0.01
    assert table3["auto_labels.yaw_mae_deg"] < 1.0 and table3["auto_labels.lateral_mae_m"] < 0.03


#: Chromium flags for a closed network (without the background-networking ones it keeps
#: trying to reach Google's hosts) and for running as root in a container.
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def _chromium() -> str:
    import shutil

    pytest.importorskip("playwright.sync_api", reason="playwright is not installed (make setup installs it)")
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None:
        pytest.skip("Debian's chromium is not installed (make setup installs it where apt-get can)")
    return path


def test_demo_report_in_a_real_browser(demo_run):
    """The demo's index.html in headless Chromium: every paper's section, every image decoded,
    no network request. AGRIVISION_SCREENSHOT=PATH keeps a screenshot (the README's)."""
    import os

    from playwright.sync_api import sync_playwright

    from agrivision.report import paper_table

    tmp_path, lines = demo_run
    page_file = tmp_path / "demo" / "index.html"
    assert page_file.is_file() and any(str(page_file) in line for line in lines)
    url = page_file.resolve().as_uri()
    requests: list[str] = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=_chromium(), args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1200, "height": 1400})
            page.on("request", lambda request: requests.append(request.url))
            page.goto(url, wait_until="load")
            sections = page.eval_on_selector_all("section.paper", "els => els.map(e => e.id)")
            widths = page.eval_on_selector_all("img", "els => els.map(e => e.complete ? e.naturalWidth : 0)")
            runs = page.eval_on_selector_all("article.run", "els => els.map(e => e.dataset.run)")
            if os.environ.get("AGRIVISION_SCREENSHOT"):
                page.screenshot(path=os.environ["AGRIVISION_SCREENSHOT"])
        finally:
            browser.close()
    assert set(sections) >= {f"paper-{key}" for key in paper_table().papers}
    # The demo's runs: seed 1 (labels, guidance, closed loop), 2, 3 and 4 — each in the page.
    assert set(runs) == {"seed1_label_quality", "seed1_guidance", "seed1_closed_loop", "seed2_semantic_map",
                         "seed3_stalk_width", "seed4_crop_lines"}
    assert len(widths) >= 6 and min(widths) > 0
    assert requests == [url]  # the page itself, nothing else (images are data: URIs)
