"""Benchmark: batch throughput (jobs per minute) on the bundled samples; print JSON.

    .venv/bin/python benchmarks/batch.py [--frames N] [--max-edge M] [--no-dask]

One batch: the small samples (Cornell box, furnace box, parallel squares,
emitter + blocker, chair under light) at ``--frames`` time codes each (one job
per input and frame, default 4 -> 20 jobs), ``maxEdge`` = ``--max-edge`` metres
(default 0.25), every job baked (``force``).  It is run

* on 1 local worker process, then on 2 (``radiosity-usd batch --workers N``);
* through a Dask distributed cluster started here (a scheduler and two
  single-threaded workers, separate processes on loopback), when ``distributed``
  is installed.

Reported per run: wall time from the call to the report (worker start-up and the
numba warm-up included, as a user sees it) and jobs per minute from that; for
local workers also the start-up (until the first job starts) and the jobs per
minute after it; the sum of the per-job bake times, and whether every job baked.
The Dask cluster is started before the timed run (``cluster_startup_s``) and its
workers are warmed inside it.  A reference line times the
same jobs baked one after another in this process (warm), the floor a batch
runner's overhead is measured against.  The machine is shared and noisy:
compare numbers measured in the same run.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SMALL = ("cornell_box", "furnace_box", "parallel_squares", "emitter_blocker", "chair_under_light")


def _config(directory: Path, tag: str, frames: int, max_edge: float) -> Path:
    cfg = directory / f"{tag}.toml"
    inputs = ", ".join(json.dumps(str(ROOT / "samples" / f"{n}.usda")) for n in SMALL)
    cfg.write_text(f'inputs = [{inputs}]\noutput = "{tag}/{{stem}}.{{frame:04}}.usda"\n'
                   f'frames = "1:{frames}"\n[settings]\nmaxEdge = {max_edge}\n')
    return cfg


class _Clock:
    """on_event hook: when the first job started and the last one finished."""

    def __init__(self):
        self.t0 = time.perf_counter()
        self.first_start = None
        self.last_done = None

    def __call__(self, ev):
        now = time.perf_counter()
        if ev[0] == "start" and self.first_start is None:
            self.first_start = now
        elif ev[0] == "done":
            self.last_done = now


def _run(run_batch, cfg, **kwargs) -> dict:
    clock = _Clock()
    rep = run_batch(cfg, force=True, on_event=clock, **kwargs)
    wall = time.perf_counter() - clock.t0
    out = _summary(rep, wall)
    if clock.first_start is not None and clock.last_done is not None:
        # local workers report when a job starts: split start-up (spawn, imports, warm-up) from the jobs
        steady = clock.last_done - clock.first_start
        out.update(startup_s=round(clock.first_start - clock.t0, 3), after_startup_s=round(steady, 3),
                   jobs_per_minute_after_startup=round(60.0 * rep["jobs_total"] / steady, 1))
    return out


def _summary(rep: dict, wall: float) -> dict:
    return {
        "jobs": rep["jobs_total"],
        "baked": rep["counts"]["baked"],
        "ok": rep["ok"],
        "wall_s": round(wall, 3),
        "jobs_per_minute": round(60.0 * rep["jobs_total"] / wall, 1),
        "sum_job_s": round(sum(r["time_s"] or 0.0 for r in rep["jobs"]), 3),
        "distinct_workers": len({r["worker"] for r in rep["jobs"]}),
    }


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _dask_cluster(directory: Path, n_workers: int):
    import distributed

    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                               "--port", str(port), "--no-dashboard"], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, start_new_session=True)]
    for i in range(n_workers):
        procs.append(subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address, "--host",
                                       "127.0.0.1", "--nthreads", "1", "--nworkers", "1", "--no-dashboard",
                                       "--local-directory", str(directory / f"dask-worker{i}")],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True))
    t0 = time.monotonic()
    client = None
    while client is None:
        try:
            client = distributed.Client(address, timeout="2s")
        except OSError:
            if time.monotonic() - t0 > 60:
                raise
            time.sleep(0.5)
    while len(client.scheduler_info()["workers"]) < n_workers:
        if time.monotonic() - t0 > 120:
            raise RuntimeError("the Dask workers did not start")
        time.sleep(0.2)
    client.close()
    return address, procs, time.monotonic() - t0


def _stop(procs) -> None:
    for p in procs[::-1]:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
    for p in procs[::-1]:
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=4, help="time codes per input (default 4: 20 jobs)")
    ap.add_argument("--max-edge", type=float, default=0.25, help="metres (default 0.25)")
    ap.add_argument("--no-dask", action="store_true", help="skip the Dask cluster run")
    args = ap.parse_args()

    from radiosity_usd.api import bake
    from radiosity_usd.batch import load_config, run_batch, warm_worker

    load_before = round(os.getloadavg()[0], 2)  # the machine is shared: how busy it was
    work = Path(tempfile.mkdtemp(prefix="radiosity_bench_batch_"))
    out = {"machine_cpus": os.cpu_count(), "frames": args.frames, "max_edge": args.max_edge, "inputs": list(SMALL)}
    try:
        # reference: the same bakes one after another in this (warm) process
        cfg = _config(work, "serial", args.frames, args.max_edge)
        jobs = load_config(cfg).jobs
        warm_worker()
        os.makedirs(work / "serial", exist_ok=True)
        t0 = time.perf_counter()
        for j in jobs:
            bake(j.input, j.output, overrides=j.overrides, time_code=j.time_code)
        t = time.perf_counter() - t0
        out["in_process_serial"] = {"jobs": len(jobs), "wall_s": round(t, 3), "jobs_per_minute": round(60 * len(jobs) / t, 1)}

        for n in (1, 2):
            cfg = _config(work, f"local{n}", args.frames, args.max_edge)
            out[f"local_{n}_workers"] = _run(run_batch, cfg, workers=n)

        if not args.no_dask:
            import importlib.util

            if importlib.util.find_spec("distributed") is None:
                out["dask"] = "distributed is not installed (pip install 'radiosity_usd[dask]')"
            else:
                address, procs, startup = _dask_cluster(work, 2)
                try:
                    cfg = _config(work, "dask", args.frames, args.max_edge)
                    out["dask_2_workers"] = dict(_run(run_batch, cfg, scheduler=address),
                                                 cluster_startup_s=round(startup, 3))
                finally:
                    _stop(procs)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    out["load_average_1min_before_after"] = [load_before, round(os.getloadavg()[0], 2)]
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
