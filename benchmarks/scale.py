"""Scale benchmark (issue 10): bake synthetic rooms of about 10k to 1M output vertices; print JSON.

    nice -n 10 .venv/bin/python benchmarks/scale.py [--vertices 10000,30000,100000,300000,1000000]
        [--max-seconds 300] [--tolerance 1e-3] [--max-shots N] [--json out/scale.json]
        [--chart docs/images/scale] [--bsp-study]

The scene comes from ``samples/build_scale.py`` (one furnished room, fixed input
polygons and lights; the output size is set by ``--max-edge``) and is written to
a temporary directory.  Every size is baked by ``radiosity_usd.bake`` in its own
child process with a wall-clock cap (``--max-seconds``): a child still running
then is killed and recorded as "did not finish" with the shots, residual and
rays it had reached.  Per size: input polygons, output vertices, shots, residual,
rays, wall time per stage (read, subdivision = receiver meshing, BSP build,
shooting, write), peak resident memory (``ru_maxrss`` of the child from
``os.wait4``, also for a killed child) and the up-front estimate of
``radiosity_usd.budget`` (memory and time) against what was measured.  Then the
fitted growth exponents (least squares in log-log) of time and memory against
output vertices, and a log-log chart (PNG + SVG).

The child times the stages by wrapping the functions ``bake`` calls
(``read_stage``, ``build_receiver_mesh``, ``build_occluders``, the ``shoot``
kernel, ``mesh_bakes`` and ``write_bake``); it does not change what they do.
``--bsp-study`` also builds the BSP tree of rooms with 2x to 8x the furniture
(input polygons) and reports its size and build time against them.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import inspect
import json
import math
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "samples"))


def setting_overrides(items) -> dict:
    """``{name: value}`` from ``NAME=VALUE`` strings (``--set``): JSON where the value looks like
    a number, list, object or true / false / null, else the string."""
    extra = {}
    for item in items:
        name, _, value = item.partition("=")
        extra[name.strip()] = json.loads(value) if value.strip()[:1] in "0123456789-.[{tfn" else value
    return extra


# ----------------------------------------------------------------------------- child


def _child(scene_path: str, out_path: str, overrides: dict) -> int:
    """One bake with stage timers; one JSON object per line on stdout."""
    import resource

    t_start = time.perf_counter()

    def emit(**kw):
        kw["t"] = round(time.perf_counter() - t_start, 4)
        kw["maxrss"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
        sys.stdout.write(json.dumps(kw) + "\n")
        sys.stdout.flush()

    import numba
    import numpy as np

    from radiosity_usd import api, budget
    from radiosity_usd.settings import Settings
    from radiosity_usd.solve import hybrid as solver
    from radiosity_usd.solve import receivers, twolevel
    from radiosity_usd.io import usd_reader, usd_writer

    settings = Settings(**overrides)
    emit(event="imported", threads=numba.get_num_threads(), settings=dataclasses.asdict(settings))

    def timed(module, name, stage, after=None):
        original = getattr(module, name)

        def wrapper(*a, **k):
            emit(event="start", stage=stage)
            t = time.perf_counter()
            r = original(*a, **k)
            info = after(r) if after is not None else {}
            emit(event="end", stage=stage, seconds=time.perf_counter() - t, **info)
            return r

        setattr(module, name, wrapper)

    def after_read(scene):
        est = budget.estimate_bake(scene, settings.resolved(scene))
        return {"input_polygons": int(scene.n_faces), "estimate": est}

    timed(usd_reader, "read_stage", "read", after_read)
    timed(receivers, "build_receiver_mesh", "subdivision",
          lambda m: {"vertices": int(m.n_vertices), "elements": int(m.n_elements)})
    # a two-level bake meshes both levels at once (coarse, fine, parents)
    timed(receivers, "build_nested_meshes", "subdivision",
          lambda r: {"vertices": int(r[1].n_vertices), "elements": int(r[1].n_elements),
                     "coarse_vertices": int(r[0].n_vertices)})
    for module in (solver, twolevel):
        timed(module, "build_occluders", "bsp",
              lambda b: {"occluder_triangles": int(b.v0.shape[0]), "bsp_nodes": int(b.n_nodes),
                         "bsp_references": int(b.n_references), "bsp_depth": int(b.depth)})
    timed(api, "mesh_bakes", "write_prepare")
    timed(usd_writer, "write_bake", "write")

    # the kernels of a shot: their own seconds (the rest of a shot's wall time is the
    # Python loop around them), subsources and rays per shot
    shot_log = {"kernel_s": 0.0, "rays": 0, "subsources": 0, "by_kernel": {}, "rays_array": None}

    def kernel_timer(name, original):
        # the shoot kernel's subsource count, found by name (its position moves as arguments are added)
        params = list(inspect.signature(getattr(original, "py_func", original)).parameters)
        i_subs = params.index("n_subs") if "n_subs" in params else None

        def wrapper(*a):
            t = time.perf_counter()
            r = original(*a)
            dt = time.perf_counter() - t
            shot_log["kernel_s"] += dt
            shot_log["by_kernel"][name] = shot_log["by_kernel"].get(name, 0.0) + dt
            if name == "shoot" and i_subs is not None:
                shot_log["subsources"] += int(a[i_subs])
                # the per-vertex ray counter: the last (V,) int64 argument
                V = a[0].shape[0]
                for x in reversed(a):
                    if isinstance(x, np.ndarray) and x.dtype == np.int64 and x.shape == (V,):
                        shot_log["rays_array"] = x
                        break
            return r

        return wrapper

    for name in ("shoot", "refine_penumbrae", "shoot_hemicubes", "gather_to_elements", "node_unshot",
                 "select_subsources", "count_front"):
        if hasattr(solver, name):
            setattr(solver, name, kernel_timer(name, getattr(solver, name)))
    state = {"last": time.perf_counter()}

    def progress(shot, residual):
        now = time.perf_counter()
        if shot_log["rays_array"] is not None:
            shot_log["rays"] += int(shot_log["rays_array"].sum())  # after every kernel of the shot
        emit(event="shot", shot=shot, residual=residual, rays=shot_log["rays"], subsources=shot_log["subsources"],
             kernel_s=round(shot_log["kernel_s"], 4), shot_s=round(now - state["last"], 4),
             by_kernel={k: round(v, 4) for k, v in shot_log["by_kernel"].items()})
        state["last"] = now

    orig_progressive = solver.shoot_progressive

    def progressive(*a, **k):
        emit(event="start", stage="shooting")
        t = time.perf_counter()
        state["last"] = t
        r = orig_progressive(*a, **k)
        emit(event="end", stage="shooting", seconds=time.perf_counter() - t)
        return r

    solver.shoot_progressive = twolevel.shoot_progressive = progressive
    result = api.bake(scene_path, out_path, settings, progress=progress)
    s = result.stats
    emit(event="done", shots=int(s["shots"]), rays=int(s["rays"]), residual=float(s["residual"]),
         converged=bool(s.get("converged", True)), vertices=int(s["vertices"]), elements=int(s["elements"]),
         time_read_s=s.get("time_read_s"), time_mesh_s=s.get("time_mesh_s"), time_bsp_s=s.get("time_bsp_s"),
         time_shoot_s=s.get("time_shoot_s"), time_write_s=s.get("time_write_s"), time_total_s=s.get("time_total_s"),
         output_bytes=os.path.getsize(out_path), kernel_s=shot_log["kernel_s"],
         penumbra_vertex_shots=s.get("penumbra_vertex_shots"), two_level=bool(s.get("two_level", False)),
         coarse_vertices=s.get("coarse_vertices"), direct_shots=s.get("direct_shots"),
         time_direct_s=s.get("time_direct_s"), time_coarse_s=s.get("time_coarse_s"),
         repeated_shots=s.get("repeated_shots"), recorded_shots=s.get("recorded_shots"),
         shot_rows_peak_bytes=s.get("shot_rows_peak_bytes"), penumbra_clips=s.get("penumbra_clips"))
    return 0


# ----------------------------------------------------------------------------- parent


def run_point(scene_path: Path, out_path: Path, overrides: dict, *, max_seconds: float) -> dict:
    """Bake one size in a child process (killed after ``max_seconds``); a row of the table."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", str(scene_path), str(out_path),
           json.dumps(overrides)]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    events: list[dict] = []
    err: list[str] = []

    def read_out():
        for line in proc.stdout:
            try:
                events.append(json.loads(line))
            except ValueError:
                err.append(line)

    def read_err():
        for line in proc.stderr:
            err.append(line)

    threads = [threading.Thread(target=read_out, daemon=True), threading.Thread(target=read_err, daemon=True)]
    for th in threads:
        th.start()
    killed = False
    while True:
        pid, status, ru = os.wait4(proc.pid, os.WNOHANG)
        if pid:
            break
        if time.perf_counter() - t0 > max_seconds:
            proc.kill()
            killed = True
            pid, status, ru = os.wait4(proc.pid, 0)
            break
        time.sleep(0.2)
    proc.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - t0
    for th in threads:
        th.join(timeout=5)
    row = summarize(events, killed=killed, wall=wall, max_seconds=max_seconds)
    row["max_edge_m"] = overrides.get("max_edge")
    row["peak_rss_bytes"] = int(ru.ru_maxrss * 1024)
    row["cpu_seconds"] = round(ru.ru_utime + ru.ru_stime, 2)
    row["exit_code"] = proc.returncode
    if proc.returncode not in (0, None) and not killed:
        row["error"] = "".join(err[-20:])
    try:
        os.unlink(out_path)
    except OSError:
        pass
    return row


def summarize(events: list[dict], *, killed: bool, wall: float, max_seconds: float) -> dict:
    row: dict = {"finished": not killed and any(e["event"] == "done" for e in events), "wall_s": round(wall, 2)}
    if killed:
        row["status"] = f"did not finish within {max_seconds:g} s"
    stages: dict = {}
    rss: dict = {}
    started = None
    for e in events:
        if e["event"] == "imported":
            row["threads"] = e["threads"]
            row["settings"] = e["settings"]
            row["rss_after_import_bytes"] = e["maxrss"]
        elif e["event"] == "start":
            started = e["stage"]
            row["reached_stage"] = started
            row.setdefault(f"{started}_started_t", e["t"])  # a two-level bake shoots twice
        elif e["event"] == "end":
            stages[e["stage"]] = round(stages.get(e["stage"], 0.0) + e["seconds"], 3)
            rss[e["stage"]] = e["maxrss"]
            for k in ("input_polygons", "estimate", "vertices", "elements", "occluder_triangles", "bsp_nodes",
                      "bsp_references", "bsp_depth", "coarse_vertices"):
                if k in e:
                    row[k] = e[k]
        elif e["event"] == "shot":
            row["shots"] = e["shot"]
            row["residual"] = e["residual"]
            row["rays"] = e["rays"]
            row["subsources"] = e["subsources"]
            row["kernel_s"] = e["kernel_s"]
            row["kernel_s_by_name"] = e.get("by_kernel")
            row["shooting_elapsed_s"] = e["t"] - next((x["t"] for x in events if x.get("stage") == "shooting"), e["t"])
        elif e["event"] == "done":
            for k in ("shots", "rays", "residual", "converged", "vertices", "elements", "output_bytes", "kernel_s"):
                row[k] = e[k]
            for k in ("two_level", "coarse_vertices", "direct_shots", "time_direct_s", "time_coarse_s",
                      "repeated_shots", "recorded_shots", "shot_rows_peak_bytes", "penumbra_clips"):
                if e.get(k) is not None:
                    row[k] = e[k]
            row["time_total_s"] = round(e["time_total_s"], 3)
    if "write_prepare" in stages or "write" in stages:
        stages["write"] = round(stages.pop("write_prepare", 0.0) + stages.get("write", 0.0), 3)
    if killed and started == "shooting":
        # until the kill (the child's clock starts about a second after the parent's)
        last_t = events[-1]["t"] if events else 0.0
        stages["shooting"] = round(max(wall - 1.0, last_t) - row.get("shooting_started_t", 0.0), 3)
        stages["shooting_incomplete"] = True
    row["stage_s"] = stages
    row["stage_peak_rss_bytes"] = rss
    shots = [e for e in events if e["event"] == "shot"]
    if shots:
        row["first_shot_s"] = shots[0]["shot_s"]
        # per-shot wall time and the kernel's share: the loop around the kernel is the rest
        row["mean_shot_s"] = round(sum(e["shot_s"] for e in shots) / len(shots), 4)
        if len(shots) > 1:
            # the first shot also loads (or, after an edit, compiles) the numba kernels
            row["mean_shot_after_first_s"] = round(sum(e["shot_s"] for e in shots[1:]) / (len(shots) - 1), 4)
        row["kernel_share"] = round(row["kernel_s"] / max(sum(e["shot_s"] for e in shots), 1e-9), 3)
        row["rss_growth_during_shooting_bytes"] = shots[-1]["maxrss"] - shots[0]["maxrss"]
        row["residual_trace"] = [[e["shot"], round(e["residual"], 6), round(e["t"], 2)] for e in shots
                                 if e["shot"] in (1, 2, 5) or e["shot"] % 25 == 0 or e is shots[-1]]
        row["shot_times_s"] = [round(e["shot_s"], 4) for e in shots]
    return row


def extrapolate(row: dict, tolerance: float) -> dict | None:
    """For a bake stopped before the tolerance: shots and seconds still needed if the
    residual kept falling at the rate of the second half of its trace (ln R linear in
    shots) and shots kept their recent mean cost (last quarter).  A projection, not a
    measurement."""
    trace = row.get("residual_trace") or []
    times = row.get("shot_times_s") or []
    if row.get("finished") or len(trace) < 4 or not times:
        return None
    last_shot = trace[-1][0]
    if last_shot < 50:
        return None  # still in the lights' and first big patches' shots: no steady decay yet
    pts = [(s, math.log(r)) for s, r, _ in trace if s >= last_shot / 2 and r > 0]
    if len(pts) < 2:
        return None
    line = _line_fit(pts)
    rate = -line[0] if line else 0.0
    if rate <= 0:
        return None
    more = math.log(trace[-1][1] / tolerance) / rate
    recent = times[-max(1, len(times) // 4):]
    per_shot = sum(recent) / len(recent)
    return {"decay_per_shot": round(rate, 6), "p_eff_measured": None, "more_shots": int(math.ceil(more)),
            "shots_to_tolerance": int(math.ceil(last_shot + more)), "recent_shot_s": round(per_shot, 4),
            "seconds_to_tolerance": round(row["wall_s"] + more * per_shot, 1)}


def fit_exponent(xs, ys):
    """Least-squares slope and intercept of log y against log x (None with fewer than 2 points)."""
    pts = [(math.log(x), math.log(y)) for x, y in zip(xs, ys) if x and y and x > 0 and y > 0]
    line = _line_fit(pts)
    if line is None:
        return None
    slope, intercept = line
    return {"exponent": round(slope, 3), "points": len(pts), "prefactor": math.exp(intercept)}


def _line_fit(pts):
    """Least-squares (slope, intercept) of y on x over ``pts`` [(x, y)]; None if fewer than
    2 points or all x equal."""
    if len(pts) < 2:
        return None
    n = len(pts)
    mx = sum(p[0] for p in pts) / n
    my = sum(p[1] for p in pts) / n
    sxx = sum((p[0] - mx) ** 2 for p in pts)
    if sxx == 0:
        return None
    slope = sum((p[0] - mx) * (p[1] - my) for p in pts) / sxx
    return slope, my - slope * mx


def derive(rows: list[dict], tolerance: float) -> None:
    """Add the projections of unfinished bakes to their rows (in place)."""
    for r in rows:
        st = r.get("stage_s", {})
        if st.get("shooting_incomplete") and "shooting_started_t" not in r:
            # rows of the first version: shooting ran until the kill, less reading, meshing,
            # BSP and about 1.5 s of imports
            st["shooting"] = round(r["wall_s"] - 1.5 - sum(st.get(k, 0.0) for k in ("read", "subdivision", "bsp")), 3)
        x = extrapolate(r, tolerance)
        r.pop("projection", None)
        if x is not None:
            rho = (r.get("estimate") or {}).get("rho")
            if rho:
                x["p_eff_measured"] = round((1.0 - rho) / x["decay_per_shot"], 1)
            r["projection"] = x


def exponents(rows: list[dict]) -> dict:
    fin = [r for r in rows if r.get("finished")]
    started = [r for r in rows if r.get("shots")]
    out = {
        "time_total_finished": fit_exponent([r["vertices"] for r in fin], [r["time_total_s"] for r in fin]),
        "peak_rss_finished": fit_exponent([r["vertices"] for r in fin], [r["peak_rss_bytes"] for r in fin]),
        "peak_rss_above_import_finished": fit_exponent(
            [r["vertices"] for r in fin], [r["peak_rss_bytes"] - r.get("rss_after_import_bytes", 0) for r in fin]),
        "peak_rss_all": fit_exponent([r["vertices"] for r in rows if r.get("vertices")],
                                     [r["peak_rss_bytes"] for r in rows if r.get("vertices")]),
        "peak_rss_above_import_all": fit_exponent(
            [r["vertices"] for r in rows if r.get("vertices")],
            [r["peak_rss_bytes"] - r.get("rss_after_import_bytes", 0) for r in rows if r.get("vertices")]),
        "first_shot_s_all": fit_exponent([r["vertices"] for r in started], [r["first_shot_s"] for r in started]),
    }
    for stage in ("subdivision", "bsp", "write"):
        pts = [(r["vertices"], r["stage_s"].get(stage)) for r in rows if r.get("vertices") and r["stage_s"].get(stage)]
        out[f"stage_{stage}"] = fit_exponent([p[0] for p in pts], [p[1] for p in pts])
    # the first K shots shoot the same patches at every size (the same scene): time of
    # shots 1..K against vertices over the sizes that reached K shots, for every K reached
    fits = []
    for k in sorted({len(r["shot_times_s"]) for r in started}):
        sel = [r for r in started if len(r["shot_times_s"]) >= k]
        f = fit_exponent([r["vertices"] for r in sel], [sum(r["shot_times_s"][:k]) for r in sel])
        if f:
            f.pop("prefactor", None)
            fits.append({"shots": k, "sizes": [r["vertices"] for r in sel], **f})
            if len(sel) >= 2:
                a, b = sel[-2], sel[-1]  # the two largest sizes: the asymptotic slope
                ta, tb = sum(a["shot_times_s"][:k]), sum(b["shot_times_s"][:k])
                fits[-1]["exponent_two_largest"] = round(math.log(tb / ta) / math.log(b["vertices"] / a["vertices"]), 3)
    out["time_first_k_shots"] = fits
    for v in out.values():
        if isinstance(v, dict):
            v.pop("prefactor", None)
    return out


def estimate_errors(rows: list[dict]) -> list[dict]:
    out = []
    for r in rows:
        est = r.get("estimate")
        if not est:
            continue
        base = r["stage_peak_rss_bytes"].get("read", r.get("rss_after_import_bytes", 0))
        e = {"target_vertices": r.get("target_vertices"), "vertices": r.get("vertices"),
             "estimated_vertices": est.get("vertices"),
             # the estimate is the memory a bake adds to a process that has read the stage
             # (as benchmarks/memory_model.py measures it): compare with peak - RSS after reading
             "estimated_extra_bytes": est["bytes"], "measured_peak_bytes": r["peak_rss_bytes"],
             "measured_extra_bytes": r["peak_rss_bytes"] - base,
             "memory_relative_error": round(est["bytes"] / max(r["peak_rss_bytes"] - base, 1) - 1.0, 3),
             "estimated_shots": est.get("shots"), "measured_shots": r.get("shots"),
             "estimated_seconds": est.get("seconds"), "finished": r.get("finished")}
        if r.get("vertices") and est.get("vertices"):
            e["vertices_relative_error"] = round(est["vertices"] / r["vertices"] - 1.0, 3)
        if r.get("finished"):
            e["measured_seconds"] = r["time_total_s"]
            e["time_relative_error"] = round(est["seconds"] / r["time_total_s"] - 1.0, 3)
            e["shots_relative_error"] = round(est["shots"] / r["shots"] - 1.0, 3)
        else:
            # only a lower bound is known: the estimate is too low if below the cap
            e["measured_seconds_at_least"] = r["wall_s"]
            if r.get("projection"):
                pr = r["projection"]
                e["projected_shots"] = pr["shots_to_tolerance"]
                e["projected_seconds"] = pr["seconds_to_tolerance"]
                e["shots_vs_projection"] = round(est["shots"] / pr["shots_to_tolerance"] - 1.0, 3)
                e["time_vs_projection"] = round(est["seconds"] / pr["seconds_to_tolerance"] - 1.0, 3)
                e["p_eff_estimated"] = est.get("p_eff")
                e["p_eff_measured"] = pr.get("p_eff_measured")
            if est.get("seconds_per_shot") and r.get("mean_shot_s"):
                e["seconds_per_shot_relative_error"] = round(est["seconds_per_shot"] / r["mean_shot_s"] - 1.0, 3)
        for stage, key in (("subdivision", "mesh_s"), ("bsp", "bsp_s"), ("write", "write_s")):
            if r["stage_s"].get(stage) and est.get(key):
                e[f"{stage}_relative_error"] = round(est[key] / r["stage_s"][stage] - 1.0, 3)
        if est.get("seconds_per_shot") and r.get("mean_shot_s"):
            e["estimated_seconds_per_shot"] = est["seconds_per_shot"]
            e["measured_mean_shot_s"] = r["mean_shot_s"]
            e["seconds_per_shot_relative_error"] = round(est["seconds_per_shot"] / r["mean_shot_s"] - 1.0, 3)
        out.append(e)
    return out


def bsp_study(tmp: Path, factors=(1, 2, 4, 8)) -> list[dict]:
    """BSP tree size and build time against input polygons: rooms with more furniture cells."""
    from build_scale import DEFAULT_CELLS

    from radiosity_usd.scenes.rooms import scale_room
    from radiosity_usd.io.usd_reader import read_stage
    from radiosity_usd.accel import build_occluders

    out = []
    nx, ny = DEFAULT_CELLS
    for f in factors:
        cx, cy = nx * (2 if f >= 2 else 1) * (2 if f >= 8 else 1), ny * (2 if f >= 4 else 1)
        path = scale_room(tmp / f"bsp_{cx}x{cy}.usda", cells=(cx, cy), lights=8)
        scene = read_stage(str(path))
        build_occluders(scene)  # warm-up
        best = None
        for _ in range(3):
            t = time.perf_counter()
            tree = build_occluders(scene)
            dt = time.perf_counter() - t
            best = dt if best is None else min(best, dt)
        st = tree.stats()
        out.append({"cells": f"{cx}x{cy}", "input_polygons": int(scene.n_faces), "occluder_triangles": st["n_triangles"],
                    "nodes": st["n_nodes"], "references": st["n_references"],
                    "references_per_occluder": round(st["references_per_occluder"], 3), "depth": st["depth"],
                    "build_s": round(best, 4)})
        print(json.dumps({"bsp": out[-1]}), file=sys.stderr, flush=True)
    tri = [r["occluder_triangles"] for r in out]
    fits = {"nodes": fit_exponent(tri, [r["nodes"] for r in out]),
            "references": fit_exponent(tri, [r["references"] for r in out]),
            "build_s": fit_exponent(tri, [r["build_s"] for r in out]),
            "build_s_over_nlogn": fit_exponent(tri, [r["build_s"] / (t * math.log2(t)) for r, t in zip(out, tri)])}
    for v in fits.values():
        if v:
            v.pop("prefactor", None)
    return {"rows": out, "exponents_vs_occluder_triangles": fits}


def chart(rows: list[dict], stem: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_t, ax_m) = plt.subplots(1, 2, figsize=(10, 4.2))
    fin = [r for r in rows if r.get("finished")]
    cut = [r for r in rows if not r.get("finished") and r.get("vertices")]
    if fin:
        capped = {r.get("settings", {}).get("max_shots") for r in fin} - {None, 100_000}
        label = "bake (finished)" if not capped else f"bake (finished, max_shots {min(capped)})"
        ax_t.loglog([r["vertices"] for r in fin], [r["time_total_s"] for r in fin], "o-", label=label)
    if cut:
        ax_t.loglog([r["vertices"] for r in cut], [r["wall_s"] for r in cut], "v", color="C3",
                    label="wall cap reached (lower bound)")
    started = [r for r in rows if r.get("shot_times_s")]
    if started:
        # the first shot shoots the same light at every size: equal work but for the mesh
        ax_t.loglog([r["vertices"] for r in started], [r["shot_times_s"][0] for r in started], "s--",
                    label="shot 1 (same light patch)")
        k8 = [r for r in started if len(r["shot_times_s"]) >= 8]
        if len(k8) >= 2:
            ax_t.loglog([r["vertices"] for r in k8], [sum(r["shot_times_s"][:8]) for r in k8], "s-.",
                        label="shots 1-8 (the 8 lights)")
    for stage, mk in (("subdivision", "^:"), ("bsp", "x:"), ("write", "d:")):
        pts = [(r["vertices"], r["stage_s"][stage]) for r in rows if r.get("vertices") and r["stage_s"].get(stage)]
        if pts:
            ax_t.loglog([p[0] for p in pts], [p[1] for p in pts], mk, label=stage)
    ax_t.axhline(300, color="grey", lw=0.8)
    ax_t.axvline(1e6, color="grey", lw=0.8)
    ax_t.set_xlabel("output vertices")
    ax_t.set_ylabel("seconds")
    ax_t.set_title("time (target: 1M vertices in 300 s)")
    ax_t.legend(fontsize=7, loc="best", framealpha=0.6)
    pts = [r for r in rows if r.get("vertices")]
    ax_m.loglog([r["vertices"] for r in pts], [r["peak_rss_bytes"] / 2**20 for r in pts], "o-", label="peak RSS")
    est = [r for r in pts if r.get("estimate")]
    # the estimate is what a bake adds to a process that has read the stage
    ax_m.loglog([r["vertices"] for r in est],
                [(r["estimate"]["bytes"] + r["stage_peak_rss_bytes"].get("read", 0)) / 2**20 for r in est], "s--",
                label="up-front estimate + RSS after reading")
    ax_m.axhline(4e9 / 2**20, color="grey", lw=0.8)  # 4 GB
    ax_m.set_xlabel("output vertices")
    ax_m.set_ylabel("MiB")
    ax_m.set_title("peak RSS (target: 4 GB at 1M)")
    ax_m.legend(fontsize=7)
    fig.tight_layout()
    stem.parent.mkdir(parents=True, exist_ok=True)
    paths = []
    for ext in ("png", "svg"):
        p = stem.with_suffix("." + ext)
        fig.savefig(p, dpi=110)
        paths.append(str(p))
    plt.close(fig)
    return paths


def targets(rows: list[dict], ex: dict) -> dict:
    by = {r.get("target_vertices"): r for r in rows}
    big, mid = by.get(1_000_000), by.get(100_000)
    t_ex = (ex.get("time_total_finished") or {}).get("exponent")
    m_ex = (ex.get("peak_rss_all") or {}).get("exponent")
    return {
        "1M_vertices_within_300_s": None if big is None else bool(big.get("finished") and big["time_total_s"] <= 300),
        "1M_vertices_peak_at_most_4_GB": None if big is None else (
            bool(big["peak_rss_bytes"] <= 4e9) if big.get("finished") else
            f"unknown (not finished; {big['peak_rss_bytes'] / 1e9:.2f} GB when stopped)"),
        "time_exponent_at_most_1.2": None if t_ex is None else bool(t_ex <= 1.2),
        "memory_exponent_at_most_1.05": None if m_ex is None else bool(m_ex <= 1.05),
        "100k_vertices_under_20_s": None if mid is None else bool(mid.get("finished") and mid["time_total_s"] < 20),
    }


def _cpu_model() -> str | None:
    """The processor's name (/proc/cpuinfo): sessions run on different machines, whose
    speeds differ by several times."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


def main(argv=None) -> int:
    if argv is None and len(sys.argv) > 1 and sys.argv[1] == "--child":
        a = sys.argv[2:]
        return _child(a[0], a[1], json.loads(a[2]))
    import build_scale

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vertices", default="10000,30000,100000,300000,1000000", help="output vertex targets")
    ap.add_argument("--max-seconds", type=float, default=300.0, help="wall-clock cap per size (default 300)")
    ap.add_argument("--tolerance", type=float, default=1e-3)
    ap.add_argument("--max-shots", type=int, default=None, help="shot cap (reported; default none)")
    ap.add_argument("--cells", default="12x8")
    ap.add_argument("--lights", type=int, default=8)
    ap.add_argument("--json", type=Path, default=None, help="also write the report here")
    ap.add_argument("--chart", type=Path, default=None, help="chart stem, e.g. docs/images/scale")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="another Settings field for every bake (recorded), e.g. penumbra_tolerance=0")
    ap.add_argument("--bsp-study", action="store_true")
    ap.add_argument("--from-json", type=Path, default=None, help="redraw the chart of an earlier report")
    args = ap.parse_args(argv)
    if args.max_seconds > 900:
        ap.error("--max-seconds above 900 (15 min) is not allowed on the shared machine")
    if args.from_json:
        # re-derive projections, exponents, estimate errors and targets; redraw the chart
        report = json.loads(args.from_json.read_text())
        rows = report["rows"]
        derive(rows, report["settings"]["tolerance"])
        ex = exponents(rows)
        report["exponents_vs_output_vertices"] = ex
        report["estimate_vs_measured"] = estimate_errors(rows)
        report["targets"] = targets(rows, ex)
        if args.chart:
            report["chart"] = chart(rows, args.chart)
        text = json.dumps(report, indent=2)
        if args.json:
            args.json.write_text(text + "\n")
        print(text)
        return 0
    started_utc = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime())
    tmp = Path(tempfile.mkdtemp(prefix="radiosity_scale_"))
    cells = build_scale._cells(args.cells)
    scene_path = build_scale.build(tmp, cells=cells, lights=args.lights)
    targets_v = [int(v) for v in args.vertices.split(",")]
    extra = setting_overrides(args.set)
    plan = build_scale.plan(scene_path, targets_v)
    print(json.dumps({"plan": plan}), file=sys.stderr, flush=True)
    rows = []
    for point in plan["points"]:
        row = {"target_vertices": point["target_vertices"]}
        overrides = dict(extra, max_edge=point["max_edge"], tolerance=args.tolerance)
        if args.max_shots is not None:
            overrides["max_shots"] = args.max_shots
        row.update(run_point(scene_path, tmp / "out.usdc", overrides, max_seconds=args.max_seconds))
        rows.append(row)
        brief = {k: row.get(k) for k in ("target_vertices", "vertices", "finished", "shots", "residual", "rays",
                                         "stage_s", "peak_rss_bytes", "time_total_s", "wall_s", "mean_shot_s")}
        print(json.dumps(brief), file=sys.stderr, flush=True)
    derive(rows, args.tolerance)
    ex = exponents(rows)
    report = {
        "benchmark": "scale",
        "scene": {"builder": "radiosity_usd.scenes.rooms.scale_room", "cells": args.cells, "lights": args.lights,
                  "input_polygons": plan["input_polygons"],
                  "vertices_per_estimated_element": plan["vertices_per_estimated_element"]},
        "settings": {"tolerance": args.tolerance, "max_shots": args.max_shots, "max_seconds": args.max_seconds,
                     "overrides": extra},
        "code": {p: hashlib.sha256((ROOT / p).read_bytes()).hexdigest()[:12]
                 for p in ("radiosity_usd/solve/hybrid.py", "radiosity_usd/kernels/shoot.py", "radiosity_usd/budget.py",
                           "radiosity_usd/accel.py", "radiosity_usd/io/usd_writer.py")},
        "started_utc": started_utc,
        "machine": {"cpus": os.cpu_count(), "cpu_model": _cpu_model(), "loadavg_at_end": os.getloadavg()},
        "rows": rows,
        "exponents_vs_output_vertices": ex,
        "estimate_vs_measured": estimate_errors(rows),
        "targets": targets(rows, ex),
    }
    if args.bsp_study:
        report["bsp_study"] = bsp_study(tmp)
    if args.chart:
        report["chart"] = chart(rows, args.chart)
    text = json.dumps(report, indent=2)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
