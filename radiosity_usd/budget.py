"""Up-front memory estimate of a bake, and the check that stops a bake too large for
the machine before it starts (instead of being killed half-way).

The model is fitted to peak resident memory measured on the bundled rooms and the
Cornell box (``benchmarks/memory_model.py`` re-measures it): the solver's state
grows with the number of elements, and :func:`radiosity_usd.meshing.estimate_elements`
predicts that number from the scene's areas and the element size before any
meshing is done.  Measured: within about 10 % on 28k to 180k elements.

Next to it, :func:`estimate_bake_time` predicts the wall-clock seconds of every
stage (reading, meshing, BSP, shooting, writing) from the same counts, the shots
to the tolerance (:func:`estimate_shots`) and the subsources per shot;
:func:`estimate_bake` returns both and :func:`announce_estimate` logs the one-line
summary before a long bake starts.  ``benchmarks/scale.py`` measures both
estimates' error (docs/scale.md).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace

import numpy as np

from .errors import SolverError
from .memory import USABLE_SHARE, available_memory, shot_rows_budget
from .settings import two_level
from .solve import hybrid  # its recording constants, read at call time
from .solve.twolevel import coarse_subsource_edge, direct_shots
from .meshing import LUMINANCE, estimate_elements, face_max_edges
from .scene import FACE_KIND_LIGHT

#: resident bytes per element the mesher's upper-bound estimate predicts (fitted on the
#: scale room at 12k to 897k output vertices, 2026-12-14, and benchmarks/memory_model.py)
BYTES_PER_ESTIMATED_ELEMENT = 950
#: resident bytes a bake needs whatever its size (kernels loaded from the cache, buffers)
FIXED_BYTES = 20 << 20
#: bytes of recorded shots (solver.ShotRows) per vertex that receives the reflectors'
#: shots (the coarse mesh's in a two-level bake), at most SHOT_ROWS_BYTES together: 13
#: per row entry, 1,000 entries (measured at the end of full bakes: the Cornell box 389,
#: the furniture room 735 when its rows filled the budget, the scale room 580 to 950,
#: the thesis room 1,032; docs/scale.md)
ROW_BYTES_PER_RECEIVER = 13_000


def estimate_bake_memory(scene, settings) -> dict:
    """{"elements": predicted upper bound of the output mesh's, "bytes": extra resident
    memory} for ``settings`` (resolved :class:`~radiosity_usd.settings.Settings`): every
    mesh's elements (a two-level bake's coarse mesh too) at ``BYTES_PER_ESTIMATED_ELEMENT``,
    and the recorded shots at ``ROW_BYTES_PER_RECEIVER`` per vertex that receives the
    reflectors' shots, at most the solver's ``SHOT_ROWS_BYTES``."""
    elements, elements_c = _mesh_elements(scene, settings)
    receivers = VERTICES_PER_ESTIMATED_ELEMENT * (elements_c if elements_c is not None else elements)
    rows = int(min(max(hybrid.SHOT_ROWS_BYTES, 0), ROW_BYTES_PER_RECEIVER * receivers))
    mesh = int(FIXED_BYTES + BYTES_PER_ESTIMATED_ELEMENT * (elements + (elements_c or 0.0)))
    return {"elements": int(elements), "bytes": mesh + rows, "mesh_bytes": mesh, "rows_bytes": rows}


def _mesh_elements(scene, settings):
    """``(output elements, coarse elements or None)``: the mesher's estimates of the
    output mesh and, in a two-level bake, of the coarse mesh (settings resolved)."""
    h = face_max_edges(scene, settings.max_edge, max_subsource_power=settings.max_subsource_power,
                       min_area=settings.area_threshold)
    elements = float(estimate_elements(scene, h))
    if not two_level(settings):
        return elements, None
    hc = face_max_edges(scene, settings.indirect_max_edge, max_subsource_power=settings.max_subsource_power,
                        min_area=settings.area_threshold)
    return elements, float(estimate_elements(scene, np.maximum(hc, h)))


def check_memory(scene, settings, *, where: str = "") -> dict:
    """Raise SolverError when the meshes' estimate exceeds the usable memory; returns the
    estimate with ``available`` (bytes or None) added and the recorded shots' part cut to
    what :func:`shot_rows_budget` leaves them (they are a cache, never the reason to stop)."""
    est = estimate_bake_memory(scene, settings)
    avail = available_memory()
    est["available"] = avail
    if avail is not None:
        est["rows_bytes"] = min(est["rows_bytes"], shot_rows_budget(hybrid.SHOT_ROWS_BYTES, max(0, avail - est["mesh_bytes"])))
        est["bytes"] = est["mesh_bytes"] + est["rows_bytes"]
    if avail is not None and est["mesh_bytes"] > USABLE_SHARE * avail:
        factor = math.sqrt(est["mesh_bytes"] / max(USABLE_SHARE * avail - FIXED_BYTES, 1.0))
        prefix = f"{where}: " if where else ""
        raise SolverError(
            f"{prefix}the bake would need about {est['bytes'] / 2**30:.2f} GiB ({est['elements']:,} elements) "
            f"but only {avail / 2**30:.2f} GiB are available; raise --max-edge to about "
            f"{settings.max_edge * factor:.3g} m (elements grow as 1 / max_edge^2), or set "
            "radiosity:maxEdgeLength on the largest prims"
        )
    return est


# ----------------------------------------------------------------------------- time

#: real vertices per element of the mesher's upper-bound estimate (scale room and the
#: furniture room: 0.34 to 0.37; benchmarks/scale.py reports it per scene)
VERTICES_PER_ESTIMATED_ELEMENT = 0.36


@dataclass(frozen=True)
class TimeModel:
    """Constants of :func:`estimate_bake_time`: seconds on the 2-core development
    machine with both numba threads.  The per-unit costs (read, meshing, BSP, rays,
    write) were refitted on 2026-12-14 to series J and K of docs/scale.md (2 vCPUs of
    an Intel Xeon with AVX-512 and AMX, reported as "Intel(R) Xeon(R) Processor");
    earlier sessions' machines were 2 to 5 times slower, and the estimate is that
    much low on them.  The machine is shared, so expect tens of percent either way."""

    read_s: float = 0.05
    """Reading the stage: a fixed part (USD, materials) ..."""
    read_polygon_s: float = 4.0e-5
    """... plus this per input polygon."""
    mesh_element_s: float = 4.5e-6
    """Receiver meshing (bisection, vertex split, textures), per estimated element."""
    bsp_s: float = 8.0e-6
    """BSP build, per ``T log2 T`` occluder triangles."""
    ray_s: float = 2.2e-7
    """One visibility ray with its form factor among 1000 occluder triangles (wall clock, 2 threads)."""
    ray_exponent: float = 0.8
    """Ray cost grows as (triangles / 1000) ** ray_exponent (docs/visibility.md)."""
    rays_per_pair: float = 0.7
    """Rays a shot casts per (vertex, subsource) pair: vertices behind a subsource cast
    none, near ones descend into its children."""
    shot_element_s: float = 5.0e-8
    """The Python loop around the kernel per shot (patch powers, gather), per element."""
    write_vertex_s: float = 4.0e-7
    """Writing the layer (mesh_bakes, USD arrays, save), per vertex."""
    record_factor: float = 2.0
    """A recorded shot (solver.ShotRows: rays to up to four points per subsource) costs
    this many unrecorded shots of the same patch."""
    row_pair_s: float = 2.0e-8
    """A repeated shot's product, per (vertex, subsource) pair of its patch."""
    first_ray_share: float = 0.25
    """The reflectors' first and recorded shots cost this share of ``ray_s`` per ray:
    most are small patches whose rays are short (fitted on the scale room's coarse mesh:
    about 4 ms a first shot, 8.6 ms a recording, at 5,271 vertices; docs/scale.md)."""
    reshoot_share: float = 0.5
    """Share of the reflecting patches that shoot more than once (the scale room: 465
    of 929 that shot, docs/scale.md)."""
    patch_share: float = 1.0 / 6.0
    """Effective share of the reflecting patches one shot's power is drawn from
    (:func:`estimate_shots`)."""


def estimate_shots(scene, settings, model: "TimeModel | None" = None) -> dict:
    """Predicted shots to reach ``settings.tolerance`` (progressive refinement, closed-room model).

    Once the lights are shot, the unshot power ``R`` (a fraction of the emitted
    power, about ``rho`` after the first bounce) is spread over the reflecting
    patches.  A shot takes the patch with the most, about ``R / P_eff``, and
    gives back ``rho`` of it, so ``R`` falls by ``(1 - rho) R / P_eff`` per shot:

        shots = n_emitting + P_eff * ln(rho / tolerance) / (1 - rho),
        P_eff = patch_share * (reflecting patches)

    with ``rho`` the area-weighted mean reflectance (luminance) of the reflecting
    faces.  If every patch cycled between 0 and the level the greedy choice shoots
    at, ``patch_share`` would be 1/2; the residual decay measured on the furniture
    room (shots 20 to 80) and the scale room (shots 50 to 316) gives about 1/6
    (docs/scale.md).  Open scenes lose power to the outside and need fewer shots.
    Returns {"shots", "p_eff", "rho", "patches"}.
    """
    from .meshing import face_areas

    model = model or TimeModel()
    area = face_areas(scene)
    sides = np.where(scene.face_double_sided, 2.0, 1.0)
    rho = scene.face_reflectance @ LUMINANCE
    emitting = (scene.face_emission @ LUMINANCE) > 0
    n_emit = int(np.sum(sides[emitting]))
    refl = (~emitting) & (rho > 0) & (area > 0)
    n_refl = int(np.sum(sides[refl]))
    if n_refl == 0 or n_emit == 0:
        return {"shots": n_emit, "p_eff": 0.0, "rho": 0.0, "patches": n_refl}
    rho_mean = float(np.sum(area[refl] * rho[refl] * sides[refl]) / np.sum(area[refl] * sides[refl]))
    p_eff = max(model.patch_share * n_refl, 1.0)
    tol = float(settings.tolerance)
    rounds = max(math.log(max(rho_mean, tol) / tol), 0.0) / max(1.0 - rho_mean, 1e-3)
    return {"shots": int(math.ceil(n_emit + p_eff * rounds)), "p_eff": p_eff, "rho": rho_mean, "patches": n_refl}


def subsources_per_patch(scene, max_subsource_edge: float, area=None) -> np.ndarray:
    """(F,) subsources the edge and aspect criteria cut each face into: the most of its
    triangles, ``area / (L^2 / 4)`` (a bisection node with longest edge ``L`` has area
    about ``L^2 / 4``) and, for thin faces, the elongation ``a / b ~ P^2 / 4A - 2`` of a
    rectangle with the face's perimeter ``P`` and area ``A`` (pieces stop at 2:1)."""
    from .meshing import face_areas

    if area is None:
        area = face_areas(scene)
    off = scene.face_offsets
    n_tri = np.diff(off) - 2
    pts = scene.points[scene.face_vertices]
    nxt = np.arange(pts.shape[0]) + 1
    last = off[1:] - 1
    nxt[last] = off[:-1]
    seg = np.linalg.norm(pts[nxt] - pts, axis=1)
    perimeter = np.add.reduceat(seg, off[:-1]) if seg.size else np.zeros(len(area))
    L = float(max_subsource_edge)
    with np.errstate(divide="ignore", invalid="ignore"):
        thin = np.where(area > 0, perimeter**2 / (4.0 * area) - 2.0, 0.0)
    return np.maximum.reduce([n_tri.astype(float), np.ceil(area / (0.25 * L * L)), np.ceil(thin)])


def mean_subsources(scene, settings, model: "TimeModel | None" = None) -> float:
    """Subsources of a typical shot: per patch ``max(triangles, area / (L^2 / 4))`` for the
    subsource edge ``L`` (a bisection node with longest edge ``L`` has area about ``L^2 / 4``),
    at least ``power / max_subsource_power`` on emitters, averaged with the shot weights
    ``area * rho`` of :func:`estimate_shots` (emitters once each)."""
    n_emit, k_emit, n_refl, k_refl = shot_subsources(scene, settings, model)
    total = n_emit + n_refl
    return (k_emit + n_refl * k_refl) / total if total else 0.0


def shot_subsources(scene, settings, model: "TimeModel | None" = None):
    """``(emitting shots, their subsources together, reflecting shots, subsources of one)``
    (:func:`mean_subsources`)."""
    from .meshing import face_areas

    area = face_areas(scene)
    L = float(settings.max_subsource_edge)
    k = subsources_per_patch(scene, L, area)
    e_lum = math.pi * (scene.face_emission @ LUMINANCE)
    sides = np.where(scene.face_double_sided, 2.0, 1.0)
    power = e_lum * area * sides
    emitting = e_lum > 0
    if power.sum() > 0:
        k = np.where(emitting, np.maximum(k, np.ceil(power / (settings.max_subsource_power * power.sum()))), k)
    rho = scene.face_reflectance @ LUMINANCE
    w = np.where(emitting, 0.0, area * rho * sides)
    shots = estimate_shots(scene, settings, model)
    n_emit = max(int(np.sum(sides[emitting])), 0)
    n_refl = max(shots["shots"] - n_emit, 0)
    k_emit = float(np.sum((k * sides)[emitting]))
    k_refl = float(np.sum(w * k) / w.sum()) if w.sum() > 0 else 0.0
    return n_emit, k_emit, n_refl, k_refl


def reflector_seconds(n_shots: int, n_patches: int, vertices: float, k_first: float, k_rep: float, ray: float,
                      loop_s: float, model: TimeModel) -> float:
    """Seconds of ``n_shots`` reflector shots at ``vertices`` receivers with the
    recorded and repeated shots of solver.ShotRows: every patch's first shot casts
    its rays (``k_first`` subsources, the typical patch's), the second shot of
    ``reshoot_share`` of them is recorded (``record_factor`` shots), the rest repeat
    recordings (``row_pair_s`` per pair, ``k_rep`` subsources: the patches that
    shoot most are the large ones).  ``loop_s``: the Python loop around every shot."""
    pairs_first = model.rays_per_pair * vertices * k_first
    pairs_rep = model.rays_per_pair * vertices * k_rep
    if hybrid.SHOT_ROWS_BYTES <= 0 or 13 * pairs_rep > hybrid.SHOT_ROWS_BYTES:
        return n_shots * (pairs_rep * ray + loop_s)
    plain = min(n_shots, hybrid.RECORD_AFTER * n_patches)
    recorded = min(n_shots - plain, int(model.reshoot_share * n_patches))
    repeated = n_shots - plain - recorded
    return ((plain + recorded * model.record_factor) * pairs_first * ray * model.first_ray_share
            + repeated * pairs_rep * model.row_pair_s
            + n_shots * loop_s)


def typical_subsources(scene, settings) -> float:
    """Subsources of the typical (median) reflecting patch (:func:`subsources_per_patch`)."""
    k = subsources_per_patch(scene, float(settings.max_subsource_edge))
    rho = scene.face_reflectance @ LUMINANCE
    refl = ((scene.face_emission @ LUMINANCE) <= 0) & (rho > 0)
    return float(np.median(k[refl])) if np.any(refl) else 0.0


def estimate_bake_time(scene, settings, model: TimeModel = TimeModel()) -> dict:
    """Predicted wall-clock seconds of a bake of ``scene`` with resolved ``settings``, per stage.

    ``elements`` from the mesher's estimate, ``vertices = VERTICES_PER_ESTIMATED_ELEMENT *
    elements``, ``T`` occluder triangles, ``shots`` and ``k`` subsources per shot from
    :func:`estimate_shots` / :func:`mean_subsources`:

        read   = read_s + read_polygon_s * polygons
        mesh   = mesh_element_s * elements
        bsp    = bsp_s * T log2 T
        shot   = rays_per_pair * vertices * k * ray_s (T / 1000) ** ray_exponent + shot_element_s * elements
        shoot  = the lights' shots + reflector_seconds(the other shots)   (bounded by settings.max_shots)
        write  = write_vertex_s * vertices

    A two-level bake (radiosity_usd/solve/twolevel.py) shoots its lights at the output
    vertices and the other shots at the coarse mesh's (its own elements, vertices
    and subsources; most of them repeated from recordings, :func:`reflector_seconds`),
    and meshes both.  Returns every term (seconds) and
    ``seconds``, their sum.
    """
    elements, elements_c = _mesh_elements(scene, settings)
    vertices = VERTICES_PER_ESTIMATED_ELEMENT * elements
    light = scene.face_kind[scene.triangle_face] == FACE_KIND_LIGHT
    # the occluders accel.build_occluders builds: none when nothing emits (no ray is cast)
    T = float(np.count_nonzero(~light)) if np.any(scene.face_emission > 0) else 0.0
    shots = estimate_shots(scene, settings, model)
    n_shots = min(shots["shots"], int(settings.max_shots))
    k = mean_subsources(scene, settings, model)
    ray = model.ray_s * (max(T, 1.0) / 1000.0) ** model.ray_exponent
    rays_per_shot = model.rays_per_pair * vertices * k
    per_shot = rays_per_shot * ray + model.shot_element_s * elements
    mesh_elements = elements
    extra = {}
    if elements_c is None:
        n_emit, k_emit, _, k_refl = shot_subsources(scene, settings, model)
        n_emit = min(n_emit, n_shots)
        shoot_s = (model.rays_per_pair * vertices * k_emit * ray + n_emit * model.shot_element_s * elements
                   + reflector_seconds(n_shots - n_emit, shots["patches"], vertices,
                                       typical_subsources(scene, settings), k_refl, ray,
                                       model.shot_element_s * elements, model))
    else:
        coarse = replace(settings, max_edge=settings.indirect_max_edge,
                         max_subsource_edge=coarse_subsource_edge(settings))
        vertices_c = VERTICES_PER_ESTIMATED_ELEMENT * elements_c
        dset, min_subs = direct_shots(settings)
        n_emit, k_emit, _, _ = shot_subsources(scene, dset, model)
        k_emit = max(k_emit, min_subs * n_emit)
        _, _, _, k_refl = shot_subsources(scene, coarse, model)
        n_emit = min(n_emit, n_shots)
        direct_s = model.rays_per_pair * vertices * k_emit * ray + n_emit * model.shot_element_s * elements
        coarse_s = reflector_seconds(n_shots - n_emit, shots["patches"], vertices_c,
                                     typical_subsources(scene, coarse), k_refl, ray,
                                     model.shot_element_s * elements_c, model)
        coarse_shot = coarse_s / max(n_shots - n_emit, 1)
        shoot_s = direct_s + coarse_s
        mesh_elements = elements + elements_c
        extra = {"coarse_vertices": int(vertices_c), "direct_s": direct_s, "coarse_seconds_per_shot": coarse_shot}
    out = {
        "vertices": int(vertices),
        "elements": int(elements),
        "occluder_triangles": int(T),
        "shots": int(n_shots),
        "p_eff": shots["p_eff"],
        "rho": shots["rho"],
        "subsources_per_shot": k,
        "rays_per_shot": rays_per_shot,
        "seconds_per_shot": per_shot,
        "read_s": model.read_s + model.read_polygon_s * scene.n_faces,
        "mesh_s": model.mesh_element_s * mesh_elements,
        "bsp_s": model.bsp_s * T * math.log2(max(T, 2.0)),
        "shoot_s": shoot_s,
        "write_s": model.write_vertex_s * vertices,
        **extra,
    }
    if extra:  # the typical shot is a coarse one
        out["seconds_per_shot"] = extra["coarse_seconds_per_shot"]
    out["seconds"] = out["read_s"] + out["mesh_s"] + out["bsp_s"] + out["shoot_s"] + out["write_s"]
    return out


def estimate_bake(scene, settings) -> dict:
    """Memory and time estimate together: :func:`estimate_bake_memory` (``elements``,
    ``bytes``) and :func:`estimate_bake_time` (every other key, ``seconds`` the total)."""
    out = estimate_bake_time(scene, settings)
    out.update(estimate_bake_memory(scene, settings))
    return out


def format_estimate(est: dict) -> str:
    """One line for a log or terminal before a long bake starts."""
    s = est["seconds"]
    if s < 120:
        t = f"{s:.0f} s"
    elif s < 7200:
        t = f"{s / 60:.0f} min"
    elif s < 172800:
        t = f"{s / 3600:.1f} h"
    else:
        t = f"{s / 86400:.0f} days"
    return (f"estimate: about {est['vertices']:,} vertices, {est['shots']:,} shots, "
            f"{est['bytes'] / 2**30:.2f} GiB extra memory, {t} "
            f"(meshing {est['mesh_s']:.1f} s, shooting {est['shoot_s']:.0f} s, writing {est['write_s']:.1f} s)")


def announce_estimate(scene, settings, *, log=None, min_seconds: float = 10.0) -> dict:
    """Estimate the bake and, when it is predicted to take at least ``min_seconds``, pass
    :func:`format_estimate`'s line to ``log`` (default: the ``radiosity_usd`` logger at INFO).
    Returns the estimate.  ``settings`` must be resolved (``Settings.resolved(scene)``)."""
    est = estimate_bake(scene, settings)
    if est["seconds"] >= min_seconds:
        if log is None:
            logging.getLogger("radiosity_usd").info(format_estimate(est))
        else:
            log(format_estimate(est))
    return est
