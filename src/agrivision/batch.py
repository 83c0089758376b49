"""Many inputs, one run each, on a Dask cluster: the engine behind ``agrivision batch``.

The engine knows nothing of commands or algorithms. A :class:`BatchJob` names an input, the run
folder its run writes and the arguments of a *runner*: a plain module-level function given by
the caller (the CLI gives one that runs an agrivision command inside the worker's process),
which Dask pickles by reference and calls on a worker. A job whose run folder holds a run that
closed cleanly (:func:`agrivision.io.runs.is_complete_run`) is skipped, so a batch rerun after a
crash or a failed input does only what is left. Results come back as jobs finish; a job that
fails (its runner reports an error, raises, or its worker dies) is one failed result and the
batch goes on.

The cluster is a :class:`distributed.Client` either way: a :class:`distributed.LocalCluster` of
worker processes with one thread each (the runs are CPU-bound and were written to own a process;
threads would share the GIL and the process's stdout / stderr), or an existing cluster reached by
its scheduler address. Dask is an optional dependency (``pip install agrivision[cluster]``),
imported only when a client is opened or jobs are run.
"""

from __future__ import annotations

import csv
import io
import os
import re
import uuid
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from agrivision.errors import ConfigError
from agrivision.io.atomic import write_text_atomic
from agrivision.io.runs import MANIFEST_NAME, is_complete_run

if TYPE_CHECKING:
    from distributed import Client

#: How to install the optional dependency, named in the error when it is missing.
INSTALL_HINT = "pip install agrivision[cluster]"
#: File of the batch summary in the batch's output folder.
SUMMARY_NAME = "summary.csv"
SUMMARY_COLUMNS = ("input", "output", "status", "seconds", "error")
Status = Literal["done", "skipped", "failed"]
#: How long to wait for an existing scheduler before giving up (Dask's default is 30 s).
CONNECT_TIMEOUT_S = 10.0


@dataclass(frozen=True)
class BatchJob:
    """One input of a batch.

    Attributes:
        input: the input as the user gave it (a path or a seed), for the summary.
        output: the run folder the job writes (absolute: a worker may run elsewhere).
        args: what the runner needs to do the job (for the CLI: the command line).
    """

    input: str
    output: Path
    args: tuple[str, ...] = ()


@dataclass(frozen=True)
class JobOutcome:
    """What a runner returns: ``error`` is one line (``None`` when the job succeeded) and
    ``seconds`` the time the job took on its worker."""

    error: str | None = None
    seconds: float = 0.0


@dataclass(frozen=True)
class JobResult:
    """A job's row of the summary: ``done``, ``skipped`` (its output was complete) or ``failed``
    (with ``error``, one line); ``seconds`` on the worker (0 when skipped)."""

    job: BatchJob
    status: Status
    seconds: float = 0.0
    error: str = ""


@dataclass
class BatchSummary:
    """Results in input order, counted by status."""

    results: list[JobResult] = field(default_factory=list)

    def count(self, status: Status) -> int:
        return sum(r.status == status for r in self.results)


def one_line(text: str) -> str:
    """``text`` with every run of white space (newlines included) collapsed to one space."""
    return " ".join(str(text).split())


# --------------------------------------------------------------------------- inputs and names

def parse_seeds(tokens: Iterable[str]) -> list[int]:
    """Seeds from ``"3"`` and inclusive ranges ``"0-9"``, in the order given.

    Raises:
        ConfigError: a token that is neither, a range that runs backwards, or a seed given twice.
    """
    seeds: list[int] = []
    for token in tokens:
        match = re.fullmatch(r"(\d+)(?:-(\d+))?", token.strip())
        if match is None:
            raise ConfigError(f"SEED '{token}': expected a seed >= 0 or a range FIRST-LAST (e.g. 0-9)")
        first = int(match.group(1))
        last = int(match.group(2)) if match.group(2) is not None else first
        if last < first:
            raise ConfigError(f"SEED '{token}': the range runs backwards (expected FIRST <= LAST)")
        seeds.extend(range(first, last + 1))
    repeated = sorted({s for s in seeds if seeds.count(s) > 1})
    if repeated:
        raise ConfigError(f"SEED: seed {repeated[0]} is given twice")
    return seeds


def _base_name(path: Path) -> str:
    # A folder's whole name (episode.v2/ stays so); a bag file's stem (drive.bag -> drive).
    return path.name if path.is_dir() else path.stem


def output_names(inputs: Sequence[str | os.PathLike[str]]) -> list[str]:
    """One output-folder name per input path, derived from it and unique among them.

    The name is the file's stem or the folder's name; inputs sharing it get their parent folders
    prepended until they differ (``north/day1/bag`` and ``south/day1/bag`` become
    ``north-day1-bag`` and ``south-day1-bag``); inputs that still share one (the same name in the
    same folder, e.g. ``a.bag`` beside ``a/``) are numbered ``a``, ``a-2``, ... in input order.
    """
    paths = [Path(os.path.abspath(p)) for p in inputs]
    bases = [_base_name(p) or "input" for p in paths]
    parents = [[part for part in p.parent.parts if part != p.anchor] for p in paths]
    depth = [0] * len(paths)

    def name(k: int) -> str:
        return "-".join([*parents[k][len(parents[k]) - depth[k]:], bases[k]])

    names = [name(k) for k in range(len(paths))]
    while True:
        # A clashing name grows by a parent folder where that can tell it apart: not between
        # inputs in the same folder, whose parents are the same all the way up.
        grown = [k for k in range(len(names)) if depth[k] < len(parents[k])
                 and any(names[j] == names[k] and parents[j] != parents[k] for j in range(len(names)))]
        if not grown:
            break
        for k in grown:
            depth[k] += 1
            names[k] = name(k)
    taken: set[str] = set()
    for k in range(len(names)):  # the first keeps its name, later ones are numbered
        if names[k] in taken:
            n = 2
            while f"{names[k]}-{n}" in taken or f"{names[k]}-{n}" in names:
                n += 1
            names[k] = f"{names[k]}-{n}"
        taken.add(names[k])
    return names


def has_incomplete_run(folder: str | os.PathLike[str]) -> bool:
    """Whether ``folder`` holds an agrivision run that did not close cleanly (an interrupted or
    failed earlier attempt): its manifest lists what it wrote, so ``--overwrite`` replaces only
    that (:class:`~agrivision.io.runs.RunWriter`)."""
    return (Path(folder) / MANIFEST_NAME).is_file() and not is_complete_run(folder)


# --------------------------------------------------------------------------- the cluster

def _distributed() -> Any:
    try:
        import distributed
    except ImportError as err:
        raise ConfigError(f"batch: needs Dask distributed, which is not installed: {INSTALL_HINT}") from err
    return distributed


@contextmanager
def open_client(workers: int | None = None, scheduler: str | None = None) -> Iterator[Client]:
    """A :class:`distributed.Client` on a new local cluster or on an existing one.

    Args:
        workers: worker processes of the local cluster (1 thread each; default: one per CPU).
        scheduler: address of an existing cluster's scheduler (``tcp://host:8786``); its workers
            are its own, so ``workers`` must be ``None``.

    Raises:
        ConfigError: Dask is not installed, ``workers`` < 1, both are given, or the scheduler
            cannot be reached within :data:`CONNECT_TIMEOUT_S`.
    """
    distributed = _distributed()
    if scheduler is not None:
        if workers is not None:
            raise ConfigError("--workers: applies to the local cluster only; the cluster at --scheduler "
                              "has its own workers")
        try:
            client = distributed.Client(scheduler, timeout=CONNECT_TIMEOUT_S)
        except (OSError, ValueError, TypeError) as err:
            raise ConfigError(f"--scheduler {scheduler}: cannot connect to a Dask scheduler there "
                              f"({one_line(str(err)) or type(err).__name__})") from err
        with client:
            yield client
        return
    n = workers if workers is not None else (os.cpu_count() or 1)
    if n < 1:
        raise ConfigError(f"--workers: expected at least 1 worker, got {n}")
    import logging

    import dask

    # processes=True, one thread each: see the module docstring. No dashboard: it would need
    # bokeh and a free port, and nobody watches a local batch's dashboard. Dask starts its workers
    # with MALLOC_TRIM_THRESHOLD_=64 KiB (memory back to the OS sooner); that made `rows detect`
    # 25 % slower here (benchmarks/batch_throughput.py), so glibc's own threshold is kept.
    with dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}), \
            distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                                     silence_logs=logging.ERROR) as cluster, \
            distributed.Client(cluster) as client:
        yield client


# --------------------------------------------------------------------------- running

def split_complete(jobs: Sequence[BatchJob], redo: bool = False) -> tuple[list[BatchJob], list[BatchJob]]:
    """``(to_run, complete)``: jobs whose output folder holds a cleanly closed run are complete
    (unless ``redo``)."""
    if redo:
        return list(jobs), []
    finished = [is_complete_run(job.output) for job in jobs]
    return ([job for job, f in zip(jobs, finished, strict=True) if not f],
            [job for job, f in zip(jobs, finished, strict=True) if f])


def run_jobs(jobs: Sequence[BatchJob], client: Client,
             runner: Callable[[BatchJob], JobOutcome]) -> Iterator[JobResult]:
    """Run every job on the cluster of ``client``; yield its result as it finishes.

    ``runner`` must be importable on the workers (a module-level function of an installed
    package): Dask sends it by reference. A job that raises, or whose worker dies, is a failed
    result with the exception's one-line text; the other jobs go on.
    """
    distributed = _distributed()
    by_key: dict[Any, BatchJob] = {}
    futures = []
    batch_id = uuid.uuid4().hex[:8]
    for k, job in enumerate(jobs):
        # pure=False: two jobs with the same arguments are still two runs; retries=0: a run that
        # failed once fails again on the same input (a lost worker is retried by the scheduler).
        future = client.submit(runner, job, key=f"agrivision-batch-{batch_id}-{k}", pure=False, retries=0)
        by_key[future.key] = job
        futures.append(future)
    try:
        for future in distributed.as_completed(futures):
            job = by_key[future.key]
            if future.status == "finished":
                outcome: JobOutcome = future.result()
                status: Status = "failed" if outcome.error is not None else "done"
                yield JobResult(job, status, outcome.seconds, outcome.error or "")
            else:  # the runner raised, its worker died (KilledWorker), or the task was cancelled
                try:
                    err = future.exception()
                except Exception as cancelled:  # a cancelled future raises instead of returning it
                    err = cancelled
                yield JobResult(job, "failed", 0.0, one_line(f"{type(err).__name__}: {err}"))
            future.release()
    finally:  # an interrupted batch (Ctrl-C, a consumer that stops) leaves nothing queued
        client.cancel([f for f in futures if not f.done()])


def run_batch(jobs: Sequence[BatchJob], runner: Callable[[BatchJob], JobOutcome], *,
              workers: int | None = None, scheduler: str | None = None,
              redo: bool = False) -> Iterator[JobResult]:
    """Skip the complete jobs (yielded first, as ``skipped``), then run the rest on a local
    cluster of at most ``workers`` processes (never more than there are jobs) or on the cluster
    at ``scheduler``; no cluster is started when nothing is left to run."""
    to_run, complete = split_complete(jobs, redo)
    yield from (JobResult(job, "skipped") for job in complete)
    if not to_run:
        return
    if scheduler is None:
        workers = min(workers if workers is not None else (os.cpu_count() or 1), len(to_run))
    with open_client(workers, scheduler) as client:
        yield from run_jobs(to_run, client, runner)


# --------------------------------------------------------------------------- summary

def summary_table(results: Iterable[JobResult], relative_to: Path | None = None) -> str:
    """The summary as CSV text (:data:`SUMMARY_COLUMNS`); outputs relative to ``relative_to``
    when they lie inside it."""
    buffer = io.StringIO()
    table = csv.writer(buffer, lineterminator="\n")
    table.writerow(SUMMARY_COLUMNS)
    for r in results:
        output = r.job.output
        if relative_to is not None and output.is_relative_to(relative_to):
            output = output.relative_to(relative_to)
        table.writerow([r.job.input, output.as_posix(), r.status, f"{r.seconds:.3f}", r.error])
    return buffer.getvalue()


def write_summary(out_dir: str | os.PathLike[str], results: Iterable[JobResult]) -> Path:
    """Write ``OUT_DIR/summary.csv`` (atomic); outputs are given relative to ``out_dir``."""
    out = Path(out_dir).absolute()
    path = out / SUMMARY_NAME
    write_text_atomic(path, summary_table(results, out))
    return path
