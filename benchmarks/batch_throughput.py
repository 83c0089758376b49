"""Batch throughput: the same ``--inputs`` small recordings through `rows detect` (RANSAC per
frame) four ways, timed in the same run, the median of ``--repeats``:

* ``plain_loop`` (the baseline): one process calls the command once per input, as a Python loop
  over ``agrivision rows detect`` would (in-process, imports warm: one untimed input first);
* ``batch_1_worker`` / ``batch_2_workers``: :func:`agrivision.batch.run_jobs` on a Dask
  LocalCluster (processes, 1 thread each) with the CLI's own jobs and runner, as
  ``agrivision batch rows detect ... --workers N`` runs them. ``end_to_end`` counts from starting
  the cluster to its shutdown (worker start-up and the workers' first imports included);
  ``warm`` is a second batch of the same inputs (fresh output folders) on the cluster that did
  the first, i.e. the rate of a long batch once the workers are up;
* ``process_per_input``: ``agrivision rows detect`` as a new process per input (the design the
  batch does not use), over the first ``--process-inputs`` inputs.

Ratios are throughput relative to ``plain_loop`` (its seconds over theirs, for the same inputs).
The inputs are copies of one simulated carrot drive (``--frames`` frames of ``--size`` NIR +
depth), so every input is the same work. The plain loop runs with the libraries' default threads;
Dask starts its workers with OMP / MKL / OpenBLAS at 1 thread. Say the machine's other load too
(``load_average`` in the output):

    .venv/bin/python benchmarks/batch_throughput.py [--inputs 8] [--frames 8] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml
from timing import cpu_name


def _simulate(root: Path, frames: int, size: tuple[int, int], inputs: int) -> tuple[list[Path], Path]:
    from agrivision.config import load_config
    from agrivision.sim.episode import EpisodeSpec, simulate_episode

    config = root / "crop_lines.yaml"
    config.write_text(yaml.safe_dump({
        "camera": {"width_px": size[0], "height_px": size[1], "vertical_fov_deg": 60.0},
        "mount": {"height_m": 0.8, "tilt_down_deg": 45.0, "lateral_m": 0.0, "forward_m": 0.0}}))
    episode = root / "episode"
    simulate_episode(EpisodeSpec(preset="carrot", frames=frames, seed=0), episode, load_config(config))
    bags = []
    for k in range(inputs):
        bag = root / "fleet" / f"robot{k}"
        shutil.copytree(episode / "bag", bag)
        bags.append(bag)
    return bags, config


def _arguments(bags: list[Path], config: Path) -> list[str]:
    return ["rows", "detect", *map(str, bags), "--method", "ransac", "-c", str(config)]


def _plain_loop(jobs: list) -> float:
    from agrivision.cli.batch import _root_command

    command = _root_command()
    started = time.perf_counter()
    for job in jobs:
        code = command.main(args=list(job.args), prog_name="agrivision", standalone_mode=False)
        assert code in (None, 0), f"{job.input}: exit code {code}"
    return time.perf_counter() - started


def _batch(bags: list[Path], config: Path, out: Path, workers: int) -> tuple[float, float]:
    """``(end_to_end_s, warm_s)`` of one cluster: the first batch with the cluster's start and
    shutdown, then a second batch of the same inputs on the warm workers."""
    from agrivision.batch import open_client, run_jobs
    from agrivision.cli.batch import build_jobs, run_in_worker

    _, first = build_jobs(_arguments(bags, config), out / "first")
    _, second = build_jobs(_arguments(bags, config), out / "second")
    started = time.perf_counter()
    with open_client(workers) as client:
        results = list(run_jobs(first, client, run_in_worker))
        first_done = time.perf_counter()
        again = list(run_jobs(second, client, run_in_worker))
        second_done = time.perf_counter()
    closed = time.perf_counter()
    failed = [r for r in [*results, *again] if r.status != "done"]
    assert not failed, failed[0]
    return (first_done - started) + (closed - second_done), second_done - first_done


#: The environment this script started with: starting a LocalCluster sets Dask's worker variables
#: (OMP_NUM_THREADS=1, ...) in its parent's os.environ too, which later subprocesses would inherit.
START_ENVIRON = dict(os.environ)


def _process_per_input(bags: list[Path], config: Path, out: Path) -> float:
    exe = Path(sys.executable).with_name("agrivision")
    started = time.perf_counter()
    for k, bag in enumerate(bags):
        subprocess.run([str(exe), "rows", "detect", str(bag), "--method", "ransac", "-c", str(config), "-o",
                        str(out / f"p{k}"), "--quiet"], check=True, env=START_ENVIRON)
    return time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--inputs", type=int, default=8)
    parser.add_argument("--frames", type=int, default=8)
    parser.add_argument("--size", type=int, nargs=2, default=(160, 120), metavar=("W", "H"))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--process-inputs", type=int, default=3)
    args = parser.parse_args()
    from agrivision.cli.batch import build_jobs

    load = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        bags, config = _simulate(root, args.frames, tuple(args.size), args.inputs)
        _, warmup = build_jobs(_arguments(bags[:1], config), root / "warmup")
        _plain_loop(warmup)  # imports and first-call set-up, untimed
        times: dict[str, list[float]] = {"plain_loop": [], "batch_1_worker.end_to_end": [],
                                         "batch_1_worker.warm": [], "batch_2_workers.end_to_end": [],
                                         "batch_2_workers.warm": [], "process_per_input": []}
        for r in range(args.repeats):
            _, jobs = build_jobs(_arguments(bags, config), root / f"plain{r}")
            times["plain_loop"].append(_plain_loop(jobs))
            for workers, key in ((1, "batch_1_worker"), (2, "batch_2_workers")):
                end_to_end, warm = _batch(bags, config, root / f"{key}{r}", workers)
                times[f"{key}.end_to_end"].append(end_to_end)
                times[f"{key}.warm"].append(warm)
            times["process_per_input"].append(
                _process_per_input(bags[:args.process_inputs], config, root / f"proc{r}"))
    med = {key: statistics.median(v) for key, v in times.items()}
    plain = med["plain_loop"]
    n = args.inputs

    def rate(seconds: float, inputs: int = n) -> dict[str, float]:
        return {"seconds": round(seconds, 2), "inputs_per_s": round(inputs / seconds, 3),
                "ratio": round((inputs / seconds) / (n / plain), 3)}

    report = {
        "command": "rows detect --method ransac", "inputs": n, "frames_per_input": args.frames,
        "image_px": list(args.size), "repeats": args.repeats, "cpu": cpu_name(), "cores": os.cpu_count(),
        "load_average": [round(x, 2) for x in load],
        "plain_loop": rate(plain),
        "batch_1_worker": {"end_to_end": rate(med["batch_1_worker.end_to_end"]),
                           "warm": rate(med["batch_1_worker.warm"])},
        "batch_2_workers": {"end_to_end": rate(med["batch_2_workers.end_to_end"]),
                            "warm": rate(med["batch_2_workers.warm"])},
        "process_per_input": {**rate(med["process_per_input"], args.process_inputs),
                              "inputs": args.process_inputs},
        # end_to_end - warm: starting the cluster, the workers' first imports, the shutdown.
        "cluster_overhead_s": {
            w: round(med[f"{w}.end_to_end"] - med[f"{w}.warm"], 2)
            for w in ("batch_1_worker", "batch_2_workers")},
    }
    print(json.dumps(report, indent=2))


if __name__ == "__main__":  # the workers are spawned processes: they import this module
    main()
