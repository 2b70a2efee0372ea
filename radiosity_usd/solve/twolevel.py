"""Two-level shooting: direct light on the output mesh, bounced light on a coarser one.

A bake to a fine mesh spends nearly all its time in the shots of reflecting
patches: thousands of them to the tolerance, each received at every output
vertex with subsources as small as the elements (docs/scale.md).  Those shots
carry light that has already bounced once: soft, without the sharp shadows of
the lights.  So (in the spirit of Cohen et al. 1986's substructuring, at the
receiving side):

1. the lights' shots (each emitting patch once, with the exact penumbrae) are
   received at the output ("fine") vertices, as in a one-level bake;
2. what the fine elements then have unshot (the light they reflect) is summed
   into the elements of a coarse mesh of the same bisection forest (every fine
   element lies inside one coarse element: power is kept exactly);
3. the coarse mesh shoots to the tolerance, on its own subsources, and every
   coarse vertex sums what it gathered before reflectance (irradiance / pi);
4. every fine vertex interpolates that, linearly inside the coarse element that
   holds it, and multiplies by its own reflectance (textures stay sharp).

The answer differs from the one-level bake by the interpolation of the
bounced light across a coarse element and by the coarser subsources of the
bounced shots: docs/scale.md measures both against one-level bakes, and
tests/test_twolevel.py checks the parts against analytic values.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from ..accel import build_occluders, occluder_faces
from ..errors import SolverError
from ..kernels.surface import locate
from ..meshing import LUMINANCE, ReceiverMesh
from ..scene import Scene
from .hybrid import shoot_progressive, stage_stats
from .loop import Solution, check_radiosity
from .receivers import nested_meshes


def coarse_elements(fine: ReceiverMesh, coarse: ReceiverMesh, node_parent: np.ndarray) -> np.ndarray:
    """(E_f,) int64: the coarse element (same face side) holding every fine element."""
    n_nodes = int(node_parent.shape[0])
    table = np.full((n_nodes, 2), -1, np.int64)
    table[coarse.element_raw, coarse.element_side.astype(np.int64)] = np.arange(coarse.n_elements)
    side = fine.element_side.astype(np.int64)
    anc = fine.element_raw.astype(np.int64).copy()
    out = table[anc, side]
    for _depth in range(128):
        todo = out < 0
        if not todo.any():
            return out
        anc[todo] = node_parent[anc[todo]]
        if np.any(anc[todo] < 0):
            raise SolverError("a fine element has no coarse ancestor: the meshes are not nested")
        out[todo] = table[anc[todo], side[todo]]
    raise SolverError("the forest is deeper than 128 levels")  # pragma: no cover


def interpolation(fine: ReceiverMesh, coarse: ReceiverMesh, cmap: np.ndarray):
    """Linear interpolation from coarse vertices to fine ones: ``(idx, w)``, each
    (V_f, 3), with ``value_f = sum_k w[:, k] * value_c[idx[:, k]]``.  A fine
    vertex is interpolated in the coarse element of one of its fine elements
    (barycentric coordinates of its point, clamped for rounding by
    :func:`radiosity_usd.kernels.surface.locate`, here with that one element as
    the only candidate); on a coarse edge both elements give the same value."""
    V = fine.n_vertices
    elem_of = np.empty(V, np.int64)
    elem_of[fine.element_vertices.reshape(-1)] = np.repeat(np.arange(fine.n_elements), 3)
    ce = cmap[elem_of]
    corners = np.ascontiguousarray(coarse.vertex_point[coarse.element_vertices], np.int64)
    tri = np.empty(V, np.int64)
    w = np.empty((V, 3))
    one = np.arange(V, dtype=np.int64)
    locate(coarse.ref_points, corners, np.arange(V + 1, dtype=np.int64), np.ascontiguousarray(ce, np.int64),
           np.ascontiguousarray(fine.ref_points[fine.vertex_point]), one, tri, w)
    return coarse.element_vertices[ce].astype(np.int64), w


def interpolate(idx: np.ndarray, w: np.ndarray, values: np.ndarray) -> np.ndarray:
    """(V_f, 3) the coarse (V_c, 3) ``values`` at the fine vertices."""
    return np.einsum("vk,vkc->vc", w, values[idx])


def transfer_unshot(fine: ReceiverMesh, coarse: ReceiverMesh, cmap: np.ndarray, unshot_fine: np.ndarray) -> np.ndarray:
    """(E_c, 3) coarse unshot radiosity with the same power per coarse element as
    the fine elements inside it."""
    power = fine.element_area[:, None] * unshot_fine
    out = np.empty((coarse.n_elements, 3))
    for ch in range(3):
        out[:, ch] = np.bincount(cmap, weights=power[:, ch], minlength=coarse.n_elements)
    return out / coarse.element_area[:, None]


def coarse_corner_unshot(fine: ReceiverMesh, coarse: ReceiverMesh, cmap: np.ndarray, field_f: np.ndarray,
                         unshot_c: np.ndarray) -> np.ndarray:
    """(E_c, 3, 3) the coarse elements' unshot radiosity at their corners: the fine
    vertices' ``field_f`` (V_f, 3) at each coarse corner (the fine element inside the
    coarse one that has the corner as a vertex), shifted so that the corners' mean is
    ``unshot_c`` (the power stays exact) and its spread scaled down where a corner would
    go negative.  The coarse shots then receive the bounced light's linear field near
    a vertex (kernels/shoot.linear_leaf_weights) from their first shot on; a corner no
    fine vertex matches keeps the mean."""
    Ec = coarse.n_elements
    cpos = coarse.ref_points[coarse.vertex_point[coarse.element_vertices]]  # (E_c, 3, 3)
    fpos = fine.ref_points[fine.vertex_point[fine.element_vertices]]  # (E_f, 3, 3)
    est = np.full((Ec, 3, 3), np.nan)
    target = cpos[cmap]  # (E_f, 3 corners, 3)
    for j in range(3):  # fine corner j against coarse corner k
        for k in range(3):
            hit = np.all(fpos[:, j] == target[:, k], axis=1)
            est[cmap[hit], k] = field_f[fine.element_vertices[hit, j]]
    miss = np.isnan(est[..., 0])
    mean_est = np.where(miss[..., None], 0.0, est).sum(axis=1) / np.maximum(3 - miss.sum(axis=1), 1)[:, None]
    est = np.where(miss[..., None], mean_est[:, None, :], est)
    dev = est - mean_est[:, None, :]
    # the largest s <= 1 with unshot_c + s dev >= 0 at every corner
    with np.errstate(divide="ignore", invalid="ignore"):
        lim = np.where(dev < 0, unshot_c[:, None, :] / -dev, np.inf)
    s = np.clip(np.min(lim, axis=1), 0.0, 1.0)  # (E_c, 3)
    return unshot_c[:, None, :] + s[:, None, :] * dev


def light_schedule(mesh: ReceiverMesh) -> np.ndarray:
    """The emitting patches, brightest (unshot power) first."""
    start = mesh.patch_leaf_start.astype(np.int64)
    if start.size == 0:
        return np.zeros(0, np.int64)
    power = np.add.reduceat(mesh.element_area * (mesh.element_emission @ LUMINANCE), start)
    lit = np.nonzero(power > 0)[0]
    return lit[np.argsort(-power[lit], kind="stable")]


#: a two-level bake's lights' shots cut each light into at least this many subsources
LIGHT_SUBSOURCES = 16


def coarse_subsource_edge(settings) -> float:
    """The subsource edge of a two-level bake's coarse shots (resolved settings): as many
    coarse elements long as the output's subsources are output elements (default:
    4 x indirect_max_edge)."""
    return settings.max_subsource_edge * settings.indirect_max_edge / settings.max_edge


def direct_shots(settings):
    """``(settings, min_subsources)`` of a two-level bake's lights' shots (resolved
    settings in).  With exact penumbrae they cut
    the lights by the coarse shots' subsource edge, but each into at least
    ``LIGHT_SUBSOURCES`` pieces: a penumbra vertex gets the exact visible part of every
    element of the light whatever the cut, which only decides (one ray per subsource)
    which vertices are flagged, while a fine cut costs rays in proportion to its
    subsources.  Measured on the blocker room (tests/test_twolevel.py): the direct
    light with 16 subsources is within 4e-6 (L1) of the one with 1,024, with 4 within
    4e-4 and with 2 within 4e-3 (penumbra vertices missed).  Other penumbra
    methods keep the output's cut."""
    if settings.penumbra != "exact":
        return settings, 1
    edge = max(settings.max_subsource_edge, coarse_subsource_edge(settings))
    return replace(settings, max_subsource_edge=edge), LIGHT_SUBSOURCES


def solve_two_level(scene: Scene, settings, *, progress=None, observer=None):
    """The uniform hybrid bake with bounced light received on a mesh of max edge
    ``settings.indirect_max_edge`` (settings resolved, :func:`radiosity_usd.settings.two_level`)."""
    coarse_edge = settings.indirect_max_edge
    coarse_sub = coarse_subsource_edge(settings)
    t0 = time.perf_counter()
    coarse, fine, parent = nested_meshes(scene, settings)
    cmap = coarse_elements(fine, coarse, parent)
    idx, w = interpolation(fine, coarse, cmap)
    t_mesh = time.perf_counter()
    bsp = build_occluders(scene, settings.bsp_seed)
    faces = occluder_faces(scene)
    t_bsp = time.perf_counter()

    unshot_f = fine.element_emission.copy()
    emitted = float(np.sum(fine.element_area * (unshot_f @ LUMINANCE)))
    dset, min_subs = direct_shots(settings)
    direct, st1 = shoot_progressive(fine, bsp, dset, progress=progress, occluder_face=faces, observer=observer,
                                    unshot=unshot_f, schedule=light_schedule(fine), min_subsources=min_subs)
    t_direct = time.perf_counter()
    unshot_c = transfer_unshot(fine, coarse, cmap, unshot_f)
    # the light the fine vertices reflect after the lights' shots is the coarse elements'
    # unshot field: linear across each, not uniform
    corner_c = coarse_corner_unshot(fine, coarse, cmap, np.maximum(direct - fine.vertex_emission, 0.0), unshot_c)
    gathered = np.zeros((coarse.n_vertices, 3))
    recv = fine.vertex_receiver[:, None]

    def bounced():
        return np.where(recv, fine.vertex_reflectance * interpolate(idx, w, gathered), 0.0)

    def coarse_observer(shot, residual, _mesh, _radiosity):
        observer(shot, residual, fine, direct + bounced())

    coarse_settings = replace(settings, max_edge=coarse_edge, max_subsource_edge=coarse_sub,
                              penumbra="off", max_shots=max(0, settings.max_shots - st1["shots"]))
    _, st2 = shoot_progressive(coarse, bsp, coarse_settings, progress=progress, occluder_face=faces,
                               observer=None if observer is None else coarse_observer, unshot=unshot_c,
                               emitted=emitted if emitted > 0 else None, gathered=gathered,
                               first_shot=st1["shots"], corner_unshot=corner_c)
    radiosity = direct + bounced()
    t_end = time.perf_counter()
    check_radiosity(radiosity)
    stats = dict(st2)
    for key in ("rays", "subsources", "time_receive_s", "time_penumbra_s", "penumbra_vertex_shots",
                "penumbra_clips", "penumbra_clip_fallbacks", "rays_recorded", "repeated_shots", "recorded_shots"):
        stats[key] = st1.get(key, 0) + st2.get(key, 0)
    stats.update(
        shots=st1["shots"] + st2["shots"],
        emitted_power_w=emitted,
        converged=bool(st2["converged"]) and st1["converged"],
        two_level=True,
        direct_shots=st1["shots"],
        coarse_shots=st2["shots"],
        coarse_max_edge=float(coarse_edge),
        coarse_subsource_edge=float(coarse_sub),
        coarse_vertices=coarse.n_vertices,
        coarse_elements=coarse.n_elements,
        time_direct_s=t_direct - t_bsp,
        time_coarse_s=t_end - t_direct,
        **stage_stats(fine, bsp, t0, t_mesh, t_bsp, t_end),
    )
    return Solution(mesh=fine, radiosity=radiosity, settings=settings, stats=stats)
