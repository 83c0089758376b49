"""Figures of the report as ``data:`` URIs (the page needs no other file): PNGs a run wrote,
scaled down, and plots drawn here with matplotlib from a run's numbers and tables."""

from __future__ import annotations

import base64
import csv
import io
from collections.abc import Sequence
from pathlib import Path

#: Widest embedded figure (px): keeps a report of many runs a few MB.
MAX_FIGURE_WIDTH_PX = 720
#: Size of the plots drawn here (inches at :data:`PLOT_DPI`).
PLOT_DPI = 90


def _data_uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def embed_png(path: Path, max_width_px: int = MAX_FIGURE_WIDTH_PX) -> str:
    """A PNG (or any image Pillow reads) as a PNG ``data:`` URI, scaled to at most
    ``max_width_px`` wide.

    Raises:
        OSError: an unreadable or undecodable file (Pillow's ``UnidentifiedImageError`` is one).
    """
    from PIL import Image

    with Image.open(path) as image:
        image.load()
        if image.width > max_width_px:
            image = image.resize((max_width_px, max(1, round(image.height * max_width_px / image.width))))
        if image.mode not in ("RGB", "RGBA", "L"):
            image = image.convert("RGB")
        buffer = io.BytesIO()
        image.save(buffer, format="PNG", optimize=True)
    return _data_uri(buffer.getvalue())


def _figure_uri(fig: object) -> str:
    import matplotlib.pyplot as plt

    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=PLOT_DPI, bbox_inches="tight")  # type: ignore[attr-defined]
    plt.close(fig)  # type: ignore[arg-type]
    return _data_uri(buffer.getvalue())


def paper_chart(labels: Sequence[str], ours: Sequence[float], paper: Sequence[float],
                units: Sequence[str]) -> str:
    """Small multiples: for each metric a pair of bars, ours beside the paper's figure.

    Args:
        labels, ours, paper, units: one entry per metric (same length, at least one).

    Returns:
        the plot as a PNG ``data:`` URI.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(labels)
    cols = min(n, 4)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(2.4 * cols, 2.2 * rows), squeeze=False)
    for k, ax in enumerate(axes.flat):
        if k >= n:
            ax.axis("off")
            continue
        ax.bar([0, 1], [ours[k], paper[k]], color=["#2e7d32", "#9e9e9e"])
        ax.set_xticks([0, 1], ["ours", "paper"])
        ax.set_title("\n".join(_wrap(labels[k], 28)), fontsize=8)
        if units[k]:
            ax.set_ylabel(units[k], fontsize=8)
        ax.tick_params(labelsize=7)
    fig.tight_layout()
    return _figure_uri(fig)


def _wrap(text: str, width: int) -> list[str]:
    import textwrap

    return textwrap.wrap(text, width)[:3] or [""]


def width_histogram(stalks_csv: Path, column: str = "width_12in_mm") -> str | None:
    """Histogram of the per-stalk widths of a ``stalks.csv`` (None when it has no widths).

    Raises:
        OSError: an unreadable file.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with stalks_csv.open(newline="", encoding="utf-8") as handle:
        widths = []
        for row in csv.DictReader(handle):
            try:
                widths.append(float(row.get(column) or "nan"))
            except ValueError:
                continue
    widths = [w for w in widths if w == w]
    if not widths:
        return None
    fig, ax = plt.subplots(figsize=(4.8, 2.6))
    ax.hist(widths, bins=30, color="#2e7d32")
    ax.set_xlabel("stalk width at 12 in (mm)")
    ax.set_ylabel("stalks")
    ax.set_title(f"{len(widths)} stalks counted", fontsize=9)
    fig.tight_layout()
    return _figure_uri(fig)


__all__ = ["embed_png", "paper_chart", "width_histogram", "MAX_FIGURE_WIDTH_PX"]
