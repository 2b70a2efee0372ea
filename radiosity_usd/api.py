"""The public entry point: ``bake(input, output)``.  The CLI and pipelines call this."""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import asdict, dataclass, fields

import numpy as np

from . import interrupts
from .version import __version__
from .budget import announce_estimate, check_memory
from .errors import OutputError, SceneError, SchemaError
from .scene import LUMINANCE, Scene
from .settings import Settings, check_combination, unused_settings
from .solve import Solution, solve


@dataclass
class BakeResult:
    scene: Scene
    solution: Solution
    output_path: str
    stats: dict


#: display exposure maps this percentile of the non-emitting vertices' luminance to 1
DISPLAY_PERCENTILE = 99.0


def display_exposure(solution: Solution) -> float:
    """Scale factor from radiance to the display-ready displayColor (see DISPLAY_PERCENTILE)."""
    m = solution.mesh
    sel = m.vertex_receiver & np.all(m.vertex_emission == 0, axis=1)
    lum = solution.radiance[sel] @ LUMINANCE
    lum = lum[lum > 0]
    if lum.size == 0:
        return 1.0
    top = float(np.percentile(lum, DISPLAY_PERCENTILE))
    return 1.0 / top if top > 0 else 1.0


def mesh_bakes(scene: Scene, solution: Solution, exposure: float = 1.0) -> list:
    """Per baked mesh: its refined points (local, stage units), triangles in the
    authored orientation, vertex radiance, and the display copy
    ``clip(exposure * radiance, 0, 1)``."""
    from .io.usd_writer import MeshBake

    mesh = solution.mesh
    radiance = solution.radiance
    v_mesh = scene.face_mesh[mesh.vertex_face]
    # every surface vertex is written, the hidden ones (under a block, black) too
    written = mesh.vertex_receiver if mesh.vertex_hidden is None else mesh.vertex_receiver | mesh.vertex_hidden
    v_mesh = np.where(written, v_mesh, -1)
    e_mesh = scene.face_mesh[mesh.element_face]
    v_order = np.argsort(v_mesh, kind="stable")
    e_order = np.argsort(e_mesh, kind="stable")
    n_m = len(scene.meshes)
    v_bounds = np.searchsorted(v_mesh[v_order], np.arange(n_m + 1))
    e_bounds = np.searchsorted(e_mesh[e_order], np.arange(n_m + 1))
    local_index = np.full(mesh.n_vertices, -1, np.int64)
    out = []
    for mi, info in enumerate(scene.meshes):
        verts = v_order[v_bounds[mi] : v_bounds[mi + 1]]
        elems = e_order[e_bounds[mi] : e_bounds[mi + 1]]
        if elems.size == 0:
            continue
        local_index[verts] = np.arange(verts.size)
        tri = local_index[mesh.element_vertices[elems]]
        if info.flip_winding:
            tri = tri[:, ::-1]
        two_layers = bool(np.any(mesh.element_side[elems] == 1))
        rad = radiance[verts]
        out.append(
            MeshBake(
                prim_path=info.prim_path,
                instance_roots=tuple(info.instance_roots),
                points=np.ascontiguousarray(mesh.ref_local[mesh.vertex_point[verts]]),
                face_vertex_counts=np.full(elems.size, 3, np.int32),
                face_vertex_indices=np.ascontiguousarray(tri.reshape(-1).astype(np.int32)),
                radiance=np.ascontiguousarray(rad),
                display_color=np.ascontiguousarray(np.clip(rad * exposure, 0.0, 1.0)),
                face_parent=scene.face_source_index[mesh.element_face[elems]].astype(np.int64),
                # a double-sided mesh is written as two single-sided layers, one per side
                double_sided=False if two_layers else None,
            )
        )
        local_index[verts] = -1
    return out


def _plain(d: dict) -> dict:
    """customLayerData takes str/int/float/bool only: drop None, cast numpy scalars."""
    out = {}
    for k, v in d.items():
        if v is None:
            continue
        if isinstance(v, dict):
            out[k] = _plain(v)
        elif isinstance(v, (bool, np.bool_)):
            out[k] = bool(v)
        elif isinstance(v, (int, np.integer)):
            out[k] = int(v)
        elif isinstance(v, (float, np.floating)):
            out[k] = float(v)
        elif isinstance(v, (list, tuple)):
            out[k] = [_plain({"x": x})["x"] for x in v if x is not None]
        else:
            out[k] = str(v)
    return out


def settings_sha256(settings: Settings) -> str:
    """The hash a bake records for its resolved settings (``customLayerData`` ``settings_sha256``):
    SHA-256 of the settings as sorted JSON, as they are written."""
    return hashlib.sha256(json.dumps(_plain(asdict(settings)), sort_keys=True).encode()).hexdigest()


def resolve_bake_settings(input_path: str, overrides: dict | None = None) -> tuple[Settings, dict, str | None]:
    """Settings from the stage's ``RadiositySettings`` prim, overridden by ``overrides``
    (``None`` values = not given); returns (Settings, every resolved key, settings prim path)."""
    from .io.usd_settings import read_stage_settings, resolve_settings

    stage_values = read_stage_settings(input_path)
    resolved = resolve_settings(stage_values, dict(overrides or {}))
    names = {f.name for f in fields(Settings)}
    settings = Settings(**{k: v for k, v in resolved.items() if k in names and v is not None})
    check_combination(settings)  # before the stage is read: a refused setting costs nothing
    return settings, resolved, getattr(stage_values, "prim_path", None)


def parse_frames(text: str) -> list[float]:
    """``"A:B"`` or ``"A:B:STEP"`` (inclusive, STEP > 0, default 1) as a list of time codes."""
    parts = str(text).split(":")
    try:
        if len(parts) not in (2, 3):
            raise ValueError
        a, b = float(parts[0]), float(parts[1])
        step = float(parts[2]) if len(parts) == 3 else 1.0
    except ValueError:
        raise SchemaError(f"frames {text!r}: expected START:END or START:END:STEP (numbers)") from None
    if not all(np.isfinite([a, b, step])) or step <= 0 or b < a:
        raise SchemaError(f"frames {text!r}: need finite START <= END and STEP > 0")
    n = int(np.floor((b - a) / step + 1e-9)) + 1
    if n > MAX_FRAMES:
        raise SchemaError(f"frames {text!r}: {n} frames, more than {MAX_FRAMES}; use a larger STEP")
    return [float(a + i * step) for i in range(n)]


#: most frames one bake may hold
MAX_FRAMES = 10_000


def _checking(progress):
    """``progress`` with a check for a swallowed Ctrl-C first (radiosity_usd/interrupts.py)."""

    def call(shot, residual):
        interrupts.check()
        if progress is not None:
            progress(shot, residual)

    return call


def bake(
    input_path: str,
    output_path: str,
    settings: Settings | None = None,
    *,
    overrides: dict | None = None,
    time_code: float | None = None,
    frames=None,
    flatten: bool | None = None,
    clamp_reflectance: bool = False,
    progress=None,
    snapshots: str | None = None,
    snapshot_every: int = 10,
    snapshot_layers: bool = False,
    announce=None,
) -> BakeResult:
    """Read ``input_path``, solve, and write the baked layer to ``output_path``.

    ``settings`` given: used as they are.  Otherwise the stage's
    ``RadiositySettings`` prim (if any) sets them, and ``overrides`` (e.g. the
    command line's flags) win over it.  ``flatten=None`` takes the stage's
    ``flatten`` output option (default False).
    ``frames`` (a list of time codes, or ``"A:B[:STEP]"``) bakes each frame
    (the stage read at that time code, solved on its own) into time samples of
    one output, all with one display exposure (the smallest of the frames', so
    no frame is pushed brighter than its own rule would); exclusive with
    ``time_code``.  The result's ``scene`` and ``solution`` are the last frame's.
    ``announce(line)``, when given, receives the one-line estimate of memory and
    time before a bake predicted to take 10 s or more.
    The input is never modified; the output is written atomically.
    """
    from .io.provenance import file_sha256, input_layers, source_files
    from .io.usd_reader import read_stage
    from .io.usd_writer import write_bake

    t0 = time.perf_counter()
    input_path = os.fspath(input_path)
    output_path = os.fspath(output_path)
    if frames is not None:
        if time_code is not None:
            raise SchemaError("give either a time code or a frame range, not both")
        frames = parse_frames(frames) if isinstance(frames, str) else [float(f) for f in frames]
        if not frames:
            raise SchemaError("the frame range is empty")
    settings_prim = None
    resolved = None
    if settings is None:
        settings, resolved, settings_prim = resolve_bake_settings(input_path, overrides)
        if flatten is None:
            flatten = bool(resolved.get("flatten") or False)
    flatten = bool(flatten)

    solved = []  # per frame: (time code, scene, solution, exposure, stats)
    t_read_total = t_solve_total = 0.0
    for t in (frames if frames is not None else [time_code]):
        t_frame = time.perf_counter()
        scene = read_stage(input_path, time=t, clamp_reflectance=clamp_reflectance)
        interrupts.check()
        t_read = time.perf_counter()
        where = "" if frames is None else f" at time {t:g}"
        if not scene.meshes:
            raise SceneError(f"{input_path}: no visible UsdGeom.Mesh prims to bake{where}")
        if not np.any(scene.face_emission > 0):
            scene.warnings.append(
                f"{input_path}: no emitters{where} (no emissiveColor > 0 and no lights); the bake is all zero"
            )
        # resolved once: every later step (memory, estimate, solve, snapshots) takes them as they are
        resolved_settings = settings.resolved(scene)
        memory = check_memory(scene, resolved_settings, where=input_path)
        # the up-front estimate of the hybrid uniform bake (radiosity_usd/budget.py; its error is
        # measured in docs/scale.md), handed to ``announce`` when it predicts 10 s or more
        estimate = None
        if resolved_settings.method == "hybrid" and resolved_settings.subdivision == "uniform":
            estimate = announce_estimate(scene, resolved_settings, log=announce or (lambda line: None))
        observer = None
        if snapshots is not None:
            observer = _snapshot_writer(input_path, scene, resolved_settings, snapshots, snapshot_every,
                                        snapshot_layers)
        solution = solve(scene, resolved_settings, progress=_checking(progress), observer=observer)
        interrupts.check()
        solution.stats["memory_estimate_bytes"] = memory["bytes"]
        if estimate is not None:
            solution.stats["time_estimate_s"] = float(estimate["seconds"])
            solution.stats["shots_estimate"] = int(estimate["shots"])
        t_solve = time.perf_counter()
        t_read_total += t_read - t_frame
        t_solve_total += t_solve - t_read
        solved.append((t, scene, solution, display_exposure(solution), dict(solution.stats)))
    t_solve = time.perf_counter()
    exposure = min(f[3] for f in solved)
    per_frame = {t: mesh_bakes(sc, sol, exposure) for t, sc, sol, _, _ in solved}
    _, scene, solution, _, last_stats = solved[-1]
    meshes = per_frame[solved[-1][0]]
    stats = dict(last_stats)
    if frames is not None:
        for key in ("shots", "rays", "time_mesh_s", "time_bsp_s", "time_shoot_s"):
            if all(key in f[4] for f in solved):
                stats[key] = sum(f[4][key] for f in solved)
        stats["residual"] = max(f[4].get("residual", 0.0) for f in solved)
        stats["converged"] = all(f[4].get("converged", True) for f in solved)
        stats["frames"] = len(solved)
    stats.update(time_read_s=t_read_total, time_solve_s=t_solve_total, meshes=len(meshes))
    layers = input_layers(input_path)
    # the textures and light textures every frame read: a change to any makes the bake stale
    files = source_files(dict.fromkeys(p for f in solved for p in f[1].source_files))
    settings_dict = _plain(asdict(solution.settings))
    # the settings this method and mesh mode did not use (their recorded values are the defaults)
    settings_dict["unused"] = unused_settings(solution.settings)
    record = {
        "version": __version__,
        "input": {
            "path": os.path.abspath(input_path),
            "sha256": file_sha256(input_path),
            "layer_paths": [d["path"] for d in layers],
            "layer_sha256": [d["sha256"] for d in layers],
            "file_paths": [d["path"] for d in files],
            "file_sha256": [d["sha256"] for d in files],
        },
        "settings_sha256": settings_sha256(solution.settings),
        "display": {
            "exposure": exposure,
            "rule": f"displayColor = clip(exposure * radiance, 0, 1); exposure puts the "
            f"{DISPLAY_PERCENTILE:g}th percentile of non-emitting vertex luminance at 1"
            + (" (the smallest over the frames)" if frames is not None else ""),
        },
        "time_code": "default" if time_code is None else float(time_code),
        "color_space": scene.color_space,
        "settings": settings_dict,
        "settings_prim": settings_prim or "",
        "warnings": list(dict.fromkeys(w for f in solved for w in f[1].warnings)),
        "flatten": flatten,
        "stats": stats,
        "units": {"radiance": "W sr^-1 m^-2", "metersPerUnit": scene.meters_per_unit},
    }
    if frames is not None:
        record["time_code"] = "frames"
        record["frames"] = [float(f[0]) for f in solved]
        record["frame_shots"] = [int(f[4].get("shots", 0)) for f in solved]
        record["frame_residuals"] = [float(f[4].get("residual", 0.0)) for f in solved]
        record["frame_vertices"] = [int(f[4].get("vertices", 0)) for f in solved]
    layer_data = {"radiosity_usd": _plain(record)}
    interrupts.check()
    write_bake(input_path, output_path, per_frame if frames is not None else meshes,
               custom_layer_data=layer_data, flatten=flatten,
               color_space=scene.color_space, time_code=scene.time_code)
    stats["time_write_s"] = time.perf_counter() - t_solve
    stats["time_total_s"] = time.perf_counter() - t0
    return BakeResult(scene=scene, solution=solution, output_path=output_path, stats=stats)


def _snapshot_writer(input_path, scene, settings, directory, every, keep_layers):
    """An observer that, every ``every`` shots, writes the intermediate bake as a layer
    (kept when ``keep_layers``) and a PNG preview rendered from it."""
    from .io.usd_writer import write_bake
    from .render import render

    if every < 1:
        raise SchemaError(f"snapshot interval must be >= 1 shot, got {every}")
    out = os.path.abspath(os.fspath(directory))
    if not os.path.isdir(out):
        try:
            os.makedirs(out)
        except OSError as e:
            raise OutputError(f"{out}: cannot create the snapshot directory ({e.strerror})") from None
    state = {"exposure": None}

    def observe(shot, residual, mesh, radiosity):
        if shot % every:
            return
        sol = Solution(mesh=mesh, radiosity=radiosity, settings=settings, stats={})
        if state["exposure"] is None:
            state["exposure"] = display_exposure(sol)  # one exposure for the whole series
        layer = os.path.join(out, f"shot_{shot:05d}.usda")
        write_bake(input_path, layer, mesh_bakes(scene, sol, state["exposure"]),
                   custom_layer_data={"radiosity_usd": {"snapshot": {"shot": shot, "residual": residual}}})
        render(layer, os.path.join(out, f"shot_{shot:05d}.png"), exposure=state["exposure"], width=320)
        if not keep_layers:
            os.unlink(layer)

    return observe


__all__ = ["bake", "BakeResult", "Settings", "mesh_bakes"]
