"""The one writer that owns a run's output folder.

Every command that fills an output folder goes through a :class:`RunWriter`, so the rules live
in one place: the folder is checked before any work starts and created only at the first write
(a run that fails on its first frame leaves nothing behind); every file goes out atomically and
is listed in a manifest (:data:`MANIFEST_NAME`), so ``--overwrite`` deletes only what a previous
run wrote and never a file agrivision did not create; the results and skipped tables and the
manifest are rewritten every few seconds, so a crash loses at most those seconds and the
manifest then says ``"complete": false``.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import time
from collections.abc import Iterable, Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path, PurePosixPath
from types import TracebackType
from typing import Any

import numpy as np
import yaml
from numpy.typing import ArrayLike

import agrivision
from agrivision.errors import ConfigError
from agrivision.io.atomic import write_text_atomic
from agrivision.io.masks import write_image, write_mask_png

#: Manifest of a run: the files it wrote, command, version, times and completion.
MANIFEST_NAME = ".agrivision-run.json"
#: File of the skipped-frames table.
SKIPPED_NAME = "skipped.csv"
SKIPPED_HEADER = ("frame", "stamp_ns", "reason")


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def _jsonable(obj: Any) -> Any:
    """Plain JSON types: numpy to Python, NaN / inf to None, keys and paths to str."""
    if isinstance(obj, np.ndarray | np.generic):
        obj = obj.tolist()
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    return str(obj) if isinstance(obj, os.PathLike) else obj


def _read_manifest(out_dir: Path) -> dict[str, Any] | None:
    path = out_dir / MANIFEST_NAME
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise ConfigError(f"{path}: cannot read the previous run's manifest ({err}); remove it "
                          "or choose another output folder") from err
    if not isinstance(data, dict) or not isinstance(data.get("files", []), list):
        raise ConfigError(f"{path}: not an agrivision run manifest")
    return data


def mark_run(out_dir: str | os.PathLike[str], command: str, files: list[str], complete: bool) -> None:
    """Write the manifest of a folder filled by writers of their own (a simulated episode: the
    bag, truth and row map): ``complete=False`` before the first file, ``True`` after the last,
    so an interrupted run is recognisable (:func:`is_complete_run`)."""
    out = Path(out_dir)
    old = _read_manifest(out) if (out / MANIFEST_NAME).is_file() else None
    started = old["started"] if old and not old.get("complete") and "started" in old else _now()
    manifest = {"agrivision": agrivision.__version__, "command": command, "started": started,
                "finished": _now() if complete else None, "complete": complete, "files": list(files)}
    write_text_atomic(out / MANIFEST_NAME, json.dumps(manifest, indent=2) + "\n")


def is_complete_run(out_dir: str | os.PathLike[str]) -> bool:
    """Whether ``out_dir`` holds a run that closed cleanly (manifest present, ``complete`` true)."""
    try:
        data = _read_manifest(Path(out_dir))
    except (ConfigError, OSError):
        return False
    return data is not None and data.get("complete") is True


class RunWriter:
    """Owns one output folder: atomic writes, results / skipped tables and the manifest.

    Use it as a context manager; a clean exit marks the run complete, an exception leaves
    ``complete`` false with everything done so far on disk.

    Args:
        out_dir: the output folder (created at the first write).
        overwrite: allow a non-empty folder; files a previous run listed are deleted at the
            first write, any other file is kept.
        resume: continue the agrivision run in the folder: its files are kept and stay listed;
            refused when the folder holds no run manifest (nothing to resume).
        command: the command line, recorded in the manifest.
        results_name: file of the results table.
        flush_interval_s: the tables and the manifest are rewritten at most this often
            (and on :meth:`close`).

    Raises:
        ConfigError: ``out_dir`` is a file, a non-empty folder without ``overwrite``, cannot
            be created or written, or holds an unreadable manifest.
    """

    def __init__(self, out_dir: str | os.PathLike[str], *, overwrite: bool = False, command: str = "",
                 results_name: str = "results.csv", flush_interval_s: float = 2.0,
                 resume: bool = False) -> None:
        self.out_dir = Path(out_dir)
        self.command = command
        self.results_name = self._rel(results_name)
        self.flush_interval_s = float(flush_interval_s)
        self._results: list[dict[str, Any]] = []
        self._skipped: list[tuple[str | int, int | None, str]] = []
        self._written: list[str] = []
        self._complete = False
        self._closed = False
        self._prepared = False
        self._started = _now()
        self._last_flush = time.monotonic()
        self._stale: list[str] = []
        if resume and overwrite:
            raise ConfigError(f"{self.out_dir}: --resume and --overwrite exclude each other")
        if resume:
            old = _read_manifest(self.out_dir) if self.out_dir.is_dir() else None
            if old is None:
                raise ConfigError(f"{self.out_dir}: nothing to resume (no agrivision run in the folder)")
            self._written = [str(f) for f in old["files"]]
        self._validate(overwrite or resume)
        if resume:
            self._stale = []  # a resumed run keeps what the run before wrote

    def _validate(self, overwrite: bool) -> None:
        out = self.out_dir
        try:
            if out.exists() and not out.is_dir():
                raise ConfigError(f"{out}: output path exists and is not a folder")
            if out.is_dir():
                if any(out.iterdir()):
                    if not overwrite:
                        raise ConfigError(f"{out}: output folder exists and is not empty (use --overwrite)")
                    old = _read_manifest(out)
                    self._stale = [str(f) for f in old["files"]] if old else []
                probe = out
            else:
                probe = next(p for p in out.absolute().parents if p.exists())
                if not probe.is_dir():
                    raise ConfigError(f"{out}: cannot create the output folder: {probe} is not a folder")
        except OSError as err:
            raise ConfigError(f"{out}: cannot use as output folder: {err}") from err
        if not os.access(probe, os.W_OK | os.X_OK):
            raise ConfigError(f"{out}: cannot write the output folder ({probe} is not writable)")

    # ------------------------------------------------------------------ paths and records

    @staticmethod
    def _rel(relpath: str | os.PathLike[str]) -> str:
        rel = PurePosixPath(os.fspath(relpath).replace("\\", "/"))
        if rel.is_absolute() or ".." in rel.parts or not rel.parts or rel.as_posix() == MANIFEST_NAME:
            raise ValueError(f"{relpath}: expected a relative path inside the output folder")
        return rel.as_posix()

    def _prepare(self) -> None:
        """At the first write: delete the previous run's files, then create the folder."""
        if self._closed:
            raise RuntimeError(f"{self.out_dir}: the run writer is closed")
        if self._prepared:
            return
        out = self.out_dir
        try:
            for name in [*self._stale, MANIFEST_NAME]:
                rel = PurePosixPath(name)
                if rel.is_absolute() or ".." in rel.parts:
                    continue  # never follow a manifest outside the folder
                target = out / rel
                if target.is_file() or target.is_symlink():
                    target.unlink()
                for parent in target.parents:
                    if parent == out or not parent.is_relative_to(out):
                        break
                    if not parent.is_dir():  # removed by the user since: nothing to tidy
                        continue
                    if any(parent.iterdir()):
                        break
                    parent.rmdir()
            out.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise ConfigError(f"{out}: cannot prepare the output folder: {err}") from err
        self._prepared = True
        self.flush()  # the incomplete manifest is there before the first file is

    def path(self, relpath: str | os.PathLike[str]) -> Path:
        """Absolute path of ``relpath`` for a caller that writes it itself (via ``atomic_path``).

        The folder is prepared; call :meth:`record` once the file is written.
        """
        rel = self._rel(relpath)
        self._prepare()
        target = self.out_dir / rel
        if rel not in self._written and (target.exists() or target.is_symlink()):
            # Not this run's, and not the previous run's (those were deleted): a foreign file.
            raise ConfigError(f"{target}: exists and was not written by agrivision; refusing to replace it "
                              "(choose another output folder)")
        return target

    def _claim(self, relpath: str | os.PathLike[str]) -> Path:
        """:meth:`path`, recorded before the file is written: a run interrupted between the
        file's rename and its recording would leave a file that no manifest lists, which the
        rerun with ``--overwrite`` would refuse as foreign."""
        target = self.path(relpath)
        self.record(relpath)
        return target

    def record(self, relpath: str | os.PathLike[str]) -> None:
        """List ``relpath`` in the manifest as written by this run."""
        rel = self._rel(relpath)
        if self._closed:
            raise RuntimeError(f"{self.out_dir}: the run writer is closed")
        if rel not in self._written:
            self._written.append(rel)
        self._maybe_flush()

    # ------------------------------------------------------------------ writers

    def write_text(self, relpath: str | os.PathLike[str], text: str) -> Path:
        """Write ``text`` to ``relpath`` (atomic); returns the written path."""
        target = self._claim(relpath)
        write_text_atomic(target, text)
        return target

    def write_json(self, relpath: str | os.PathLike[str], obj: Any) -> Path:
        """Write ``obj`` as JSON (indent 2, sorted keys, NaN / inf as null, numpy as lists)."""
        text = json.dumps(_jsonable(obj), indent=2, sort_keys=True, allow_nan=False)
        return self.write_text(relpath, text + "\n")

    def write_config(self, model: Any, name: str = "config.yaml") -> Path:
        """Write a pydantic config model (or a plain mapping) as YAML."""
        data = model.model_dump(mode="json") if hasattr(model, "model_dump") else dict(model)
        return self.write_text(name, yaml.safe_dump(data, sort_keys=False))

    def write_image(self, relpath: str | os.PathLike[str], array: ArrayLike) -> Path:
        """Write an ``(H, W, 3)`` uint8 RGB image (PNG / JPEG by suffix)."""
        target = self._claim(relpath)
        write_image(target, array)
        return target

    def write_mask(self, relpath: str | os.PathLike[str], mask: ArrayLike) -> Path:
        """Write an ``(H, W)`` uint8 class mask as a lossless PNG."""
        target = self._claim(relpath)
        write_mask_png(target, mask)
        return target

    def write_csv(self, relpath: str | os.PathLike[str], columns: Sequence[str],
                  rows: Iterable[Mapping[str, Any]]) -> Path:
        """Write a table with the header ``columns`` (each row a mapping of those keys; atomic)."""
        buffer = io.StringIO()
        table = csv.DictWriter(buffer, list(columns), lineterminator="\n")
        table.writeheader()
        table.writerows(rows)
        return self.write_text(relpath, buffer.getvalue())

    def write_metrics(self, metrics: dict[str, Any]) -> Path:
        """Write ``metrics.json``."""
        return self.write_json("metrics.json", metrics)

    # ------------------------------------------------------------------ tables

    def add_result(self, row: dict[str, Any]) -> None:
        """Append a row to the results table; its columns are the first row's keys.

        Raises:
            ValueError: the row's keys differ from the first row's.
        """
        if self._results and set(row) != set(self._results[0]):
            raise ValueError(f"{self.results_name}: result keys {sorted(row)} differ from the "
                             f"columns {list(self._results[0])}")
        self._prepare()
        self._results.append(dict(row))
        self.record(self.results_name)

    def skip(self, frame: str | int, stamp_ns: int | None, reason: str) -> None:
        """Append a frame to the skipped table (the reason collapsed to one line)."""
        self._prepare()
        self._skipped.append((frame, stamp_ns, " ".join(str(reason).split())))
        self.record(SKIPPED_NAME)

    def _csv(self, relpath: str, header: list[str], rows: list[list[Any]]) -> None:
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(header)
        writer.writerows(rows)
        target = self.out_dir / relpath
        if relpath not in self._written:
            if target.exists():
                raise ConfigError(f"{target}: exists and was not written by agrivision; refusing to replace "
                                  "it (choose another output folder)")
            self._written.append(relpath)
        write_text_atomic(target, buf.getvalue())

    def _maybe_flush(self) -> None:
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            self.flush()

    def flush(self) -> None:
        """Rewrite the results and skipped tables and the manifest now (atomic)."""
        if not self._prepared:
            return
        if self._results:
            cols = list(self._results[0])
            self._csv(self.results_name, cols, [[r[c] for c in cols] for r in self._results])
        if self._skipped:
            self._csv(SKIPPED_NAME, list(SKIPPED_HEADER),
                      [[f, "" if s is None else s, r] for f, s, r in self._skipped])
        write_text_atomic(self.out_dir / MANIFEST_NAME,
                          json.dumps(self.manifest(), indent=2, sort_keys=False) + "\n")
        self._last_flush = time.monotonic()

    # ------------------------------------------------------------------ state

    def manifest(self) -> dict[str, Any]:
        """The manifest as written to :data:`MANIFEST_NAME`."""
        return {"agrivision": agrivision.__version__, "command": self.command,
                "started": self._started, "finished": _now() if self._closed else None,
                "complete": self._complete, "n_results": len(self._results),
                "n_skipped": len(self._skipped), "files": list(self._written)}

    def summary(self) -> str:
        """One line for the CLI, e.g. ``"12 results, 0 skipped, 14 files in out/"``."""
        return (f"{len(self._results)} results, {len(self._skipped)} skipped, "
                f"{len(self._written)} files in {self.out_dir}")

    @property
    def results(self) -> list[dict[str, Any]]:
        """Rows added so far."""
        return list(self._results)

    @property
    def skipped(self) -> list[tuple[str | int, int | None, str]]:
        """``(frame, stamp_ns, reason)`` of each skipped frame."""
        return list(self._skipped)

    @property
    def written(self) -> list[str]:
        """Relative POSIX paths written by this run, in order."""
        return list(self._written)

    @property
    def complete(self) -> bool:
        """Whether the run was closed cleanly."""
        return self._complete

    def close(self, *, complete: bool = True) -> None:
        """Flush everything and write the final manifest (idempotent).

        A run that wrote nothing leaves nothing on disk.
        """
        if self._closed:
            return
        self._closed = True
        self._complete = complete
        self.flush()

    def __enter__(self) -> RunWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close(complete=exc_type is None)
