"""What the report reads from a run folder: ``metrics.json``, ``config.yaml``, the manifest and
the figures the run wrote. Reading never raises for a damaged run: what is missing or malformed
becomes a line in :attr:`RunRecord.problems`."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from agrivision.report.papers import guess_experiment

METRICS_FILE, CONFIG_FILE = "metrics.json", "config.yaml"
MANIFEST_FILE = ".agrivision-run.json"
#: Figures a run wrote that the report embeds: top-level PNGs, at most this many per run
#: (a run's per-frame files live in sub-folders and are not embedded).
MAX_FIGURES = 8


@dataclass
class RunRecord:
    """One run folder as the report sees it.

    Attributes:
        path: the folder.
        experiment: the experiment's name (metrics.json's ``experiment``, else guessed from its
            keys; None when unknown).
        metrics: the flat metrics (None when missing or malformed).
        problems: what could not be read, one line each.
        config_text: ``config.yaml`` as written (None when missing).
        figures: the PNG files to embed.
        written: when ``metrics.json`` (else the folder) was last written, ISO 8601 UTC.
        manifest: the run manifest (command, version, times), where the run wrote one.
    """

    path: Path
    experiment: str | None = None
    metrics: dict[str, Any] | None = None
    problems: list[str] = field(default_factory=list)
    config_text: str | None = None
    figures: list[Path] = field(default_factory=list)
    written: str = ""
    manifest: dict[str, Any] = field(default_factory=dict)

    @property
    def readable(self) -> bool:
        """Whether the folder exists and is a folder (a report needs at least one)."""
        return self.path.is_dir()

    def value(self, key: str) -> float | None:
        """The finite number stored under ``key`` (None when absent, null or not a number)."""
        raw = (self.metrics or {}).get(key)
        if isinstance(raw, bool) or not isinstance(raw, int | float):
            return None
        return float(raw) if math.isfinite(raw) else None


def _mtime(path: Path) -> str:
    return datetime.fromtimestamp(path.stat().st_mtime, UTC).isoformat(timespec="seconds")


def read_run(path: str | Path) -> RunRecord:
    """Read a run folder (never raises; see :class:`RunRecord`)."""
    folder = Path(path)
    record = RunRecord(folder)
    if not folder.is_dir():
        record.problems.append(f"{folder}: not a folder")
        return record
    metrics_path = folder / METRICS_FILE
    if not metrics_path.is_file():
        record.problems.append(f"{metrics_path}: missing (the run did not finish, or is no experiment run)")
    else:
        try:
            loaded = json.loads(metrics_path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            record.problems.append(f"{metrics_path}: not valid JSON ({str(err).splitlines()[0]})")
        else:
            if isinstance(loaded, dict):
                record.metrics = loaded
            else:
                record.problems.append(f"{metrics_path}: expected a JSON object, got {type(loaded).__name__}")
    if record.metrics is not None:
        named = record.metrics.get("experiment")
        record.experiment = named if isinstance(named, str) else guess_experiment(record.metrics)
        if record.experiment is None:
            record.problems.append(f"{metrics_path}: no experiment named and none recognised from its keys")
    config_path = folder / CONFIG_FILE
    if config_path.is_file():
        record.config_text = config_path.read_text(encoding="utf-8", errors="replace")
    manifest_path = folder / MANIFEST_FILE
    if manifest_path.is_file():
        try:
            manifest = json.loads(manifest_path.read_text(encoding="utf-8"))
            record.manifest = manifest if isinstance(manifest, dict) else {}
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            record.problems.append(f"{manifest_path}: not valid JSON")
    record.figures = sorted(folder.glob("*.png"))[:MAX_FIGURES]
    record.written = _mtime(metrics_path if metrics_path.is_file() else folder)
    return record


__all__ = ["RunRecord", "read_run", "METRICS_FILE", "CONFIG_FILE", "MAX_FIGURES"]
