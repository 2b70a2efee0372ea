"""Whole-solver form-factor methods besides the hybrid (``Settings.method``; thesis ch. 3 and §4.4).

* ``"hybrid"`` (default, :mod:`radiosity_usd.solve.hybrid`): the thesis' ch. 4
  solver, vertex radiosity, subsources by the §3.4 guidelines, Baum's analytic
  form factor, BSP rays (optionally the hemicube pre-test).
* ``"hemicube"`` (:func:`solve_hemicube`): Cohen & Greenberg (1985) with
  progressive shooting (Cohen, Chen, Wallace & Greenberg 1988): radiosity on
  *elements*; a hemicube of ``Settings.hemicube_resolution`` at the centre of
  each shooting element, an item buffer of every receiving element (visibility
  comes with it), the delta form factors of the pixels showing an element
  summed into ``F(shooter -> element)``; vertex values are the area-weighted
  mean of the adjacent elements' at the end.
* ``"wallace"`` (:func:`solve_wallace`): Wallace, Elmquist & Haines (1989):
  ray-traced *vertex* radiosity, the shooting patch cut into disks, each disk
  one BSP ray and thesis Eq. 4.

Both are :class:`~radiosity_usd.solve.loop.Shots` strategies of the one
progressive loop, on the same textured :class:`~radiosity_usd.meshing.ReceiverMesh`
as the hybrid, and return the same :class:`~radiosity_usd.solve.loop.Solution`.
"""

from __future__ import annotations

import heapq
import time

import numpy as np

from ..accel import build_occluders
from ..errors import SolverError
from ..kernels.methods import (
    element_to_vertex, hemicube_delta_form_factors, hemicube_receive, hemicube_slot_form_factors,
    render_item_buffers, wallace_shoot,
)
from ..kernels.shoot import gather_to_elements, node_unshot, select_subsources
from ..meshing import LUMINANCE, ReceiverMesh
from ..scene import FACE_KIND_LIGHT, FACE_KIND_OCCLUDER, Scene
from .hybrid import HEMICUBE_BATCH_BYTES
from .loop import Shots, Solution, check_radiosity, progressive
from .receivers import uniform_mesh

#: at most this many elements shoot at once (one batch of hemicubes); a batch
#: takes the elements with the most unshot power, down to BATCH_POWER_SHARE of
#: the largest, so the order stays close to one-at-a-time progressive shooting
HEMICUBE_MAX_BATCH = 32
BATCH_POWER_SHARE = 0.5


def _finish_stats(stats, mesh, t0, t_mesh, t_prep, t_end, method):
    stats.update(time_mesh_s=t_mesh - t0, time_bsp_s=t_prep - t_mesh, time_shoot_s=t_end - t_prep,
                 vertices=mesh.n_vertices, elements=mesh.n_elements, method=method)
    return stats


# ------------------------------------------------------------------ hemicube
class HemicubeScene:
    """The item-buffer geometry of a mesh: one *slot* per geometric element triangle.

    A double-sided face has two elements per triangle (front and back side);
    a hemicube sees the triangle once and credits the side that faces the
    shooter.  Occluder-only faces are slots with no element; lights neither
    occlude nor receive (as in the hybrid's BSP tree) and are not rendered.

    Arrays: ``v0, e1, e2 (S, 3)`` triangle corner and edges, ``slot_id (S,)``
    int32 ``0..S-1``, ``front, back (S,)`` int32 elements (-1 none),
    ``point, normal (S, 3)`` a corner and the front unit normal.
    """

    def __init__(self, scene: Scene, mesh: ReceiverMesh):
        E = mesh.n_elements
        leaf = np.nonzero(mesh.node_child_count == 0)[0]  # node of each element, in element order
        corners = mesh.node_points[leaf]  # (E, 3, 3), wound as the element's side
        kind = scene.face_kind[mesh.element_face]
        front = np.nonzero((mesh.element_side == 0) & (kind != FACE_KIND_LIGHT))[0]
        # the back copy of a double-sided face has the same leaf order as its front
        back_of = np.full(E, -1, np.int64)
        p_front = {int(f): p for p, (f, s) in enumerate(zip(mesh.patch_face, mesh.patch_side)) if s == 0}
        for p, (f, s) in enumerate(zip(mesh.patch_face, mesh.patch_side)):
            if s == 1:
                q = p_front[int(f)]
                a0, a1 = int(mesh.patch_leaf_start[q]), int(mesh.patch_leaf_stop[q])
                b0 = int(mesh.patch_leaf_start[p])
                back_of[a0:a1] = np.arange(b0, b0 + (a1 - a0))
        tri = corners[front]
        occ = scene.face_kind[scene.triangle_face] == FACE_KIND_OCCLUDER
        otri = scene.points[scene.triangles[occ]]
        all_tri = np.concatenate([tri, otri]) if otri.size else tri
        self.v0 = np.ascontiguousarray(all_tri[:, 0])
        self.e1 = np.ascontiguousarray(all_tri[:, 1] - all_tri[:, 0])
        self.e2 = np.ascontiguousarray(all_tri[:, 2] - all_tri[:, 0])
        S = all_tri.shape[0]
        self.n_slots = S
        self.slot_id = np.arange(S, dtype=np.int32)
        self.front = np.full(S, -1, np.int32)
        self.back = np.full(S, -1, np.int32)
        self.front[: front.size] = front
        self.back[: front.size] = back_of[front]
        n = np.cross(self.e1, self.e2)
        ln = np.linalg.norm(n, axis=1)
        self.normal = np.ascontiguousarray(n / np.where(ln > 0, ln, 1.0)[:, None])
        self.point = self.v0
        # shooting elements: centre, normal (the emitting side), area
        self.elem_centre = np.ascontiguousarray(corners.mean(axis=1))
        self.elem_normal = np.ascontiguousarray(mesh.node_normal[leaf])
        # an element reflects the mean of its vertices' reflectance (textures vary across it)
        self.elem_rho = np.ascontiguousarray(mesh.vertex_reflectance[mesh.element_vertices].mean(axis=1))
        self.elem_recv = np.ascontiguousarray(mesh.vertex_receiver[mesh.element_vertices[:, 0]])


def hemicube_element_form_factors(hs: HemicubeScene, elements: np.ndarray, resolution: int, near: float) -> np.ndarray:
    """(K, S) ``F(element -> slot)`` by a hemicube of ``resolution`` at each of ``elements``' centres.

    Includes visibility (the item buffer keeps the nearest triangle per pixel).
    A row sums to at most the sum of the delta form factors (``1 + O(R^-2)``).
    """
    R = int(resolution)
    el = np.asarray(elements, np.int64)
    K = el.shape[0]
    ids = np.empty((K, 5, R, R), np.int32)
    depth = np.empty((K, 5, R, R))
    render_item_buffers(np.ascontiguousarray(hs.elem_centre[el]), np.ascontiguousarray(hs.elem_normal[el]), R, near,
                        hs.v0, hs.e1, hs.e2, ids, depth)
    F = np.empty((K, hs.n_slots))
    hemicube_slot_form_factors(ids, hemicube_delta_form_factors(R), hs.n_slots, F)
    return F


class HemicubeShots(Shots):
    """Element radiosity by hemicubes at the shooting elements' centres (see module doc)."""

    def __init__(self, scene: Scene, mesh: ReceiverMesh, settings):
        self.mesh, self.settings = mesh, settings
        self.hs = hs = HemicubeScene(scene, mesh)
        self.R = R = int(settings.hemicube_resolution)
        self.dff = hemicube_delta_form_factors(R)
        self.batch = batch = max(1, min(HEMICUBE_MAX_BATCH, HEMICUBE_BATCH_BYTES // (5 * R * R * 12)))
        self.ids = np.empty((batch, 5, R, R), np.int32)
        self.depth = np.empty((batch, 5, R, R))
        self.F = np.empty((batch, hs.n_slots))
        self.area = mesh.element_area
        self.unshot = mesh.element_emission.copy()
        self.element_radiosity = mesh.element_emission.copy()
        self.d_rad = np.zeros((mesh.n_elements, 3))
        self.lum = LUMINANCE.copy()
        self.power = self.area * (self.unshot @ self.lum)
        self.emitted = float(self.power.sum())

    def residual(self) -> float:
        return float(self.power.sum()) / self.emitted if self.emitted > 0 else 0.0

    def next(self, remaining: int):
        # the elements with the most unshot power shoot together (one batch of hemicubes)
        power, E = self.power, self.mesh.n_elements
        k = min(self.batch, remaining, E)
        top = np.argpartition(-power, k - 1)[:k] if k < E else np.arange(E)
        top = top[np.argsort(-power[top], kind="stable")]
        top = top[power[top] >= BATCH_POWER_SHARE * power[top[0]]]
        return top[power[top] > 0.0]

    def shoot(self, top) -> int:
        hs, R, k = self.hs, self.R, top.shape[0]
        render_item_buffers(np.ascontiguousarray(hs.elem_centre[top]), np.ascontiguousarray(hs.elem_normal[top]), R,
                            self.settings.ray_epsilon, hs.v0, hs.e1, hs.e2, self.ids[:k], self.depth[:k])
        hemicube_slot_form_factors(self.ids[:k], self.dff, hs.n_slots, self.F[:k])
        u = np.ascontiguousarray(self.unshot[top])
        hemicube_receive(self.F[:k], np.ascontiguousarray(hs.elem_centre[top]), np.ascontiguousarray(self.area[top]),
                         u, hs.front, hs.back, hs.point, hs.normal, self.area, hs.elem_rho, hs.elem_recv, self.d_rad)
        self.unshot[top] = 0.0
        self.unshot += self.d_rad
        self.element_radiosity += self.d_rad
        self.power = self.area * (self.unshot @ self.lum)
        return k

    def radiosity(self) -> np.ndarray:
        """Vertex values: the area-weighted mean of the adjacent elements'; emitters that
        do not receive (lights) keep their own emission at their vertices."""
        mesh = self.mesh
        vertex_b = np.empty((mesh.n_vertices, 3))
        element_to_vertex(mesh.element_vertices, self.area, self.element_radiosity, mesh.n_vertices, vertex_b)
        return np.ascontiguousarray(np.where(mesh.vertex_receiver[:, None], vertex_b, mesh.vertex_emission))


def solve_hemicube(scene: Scene, settings, *, progress=None, observer=None):
    """Cohen & Greenberg hemicube radiosity with progressive shooting on elements (see module doc).

    ``settings`` is a resolved :class:`~radiosity_usd.settings.Settings`; its
    ``hemicube_resolution`` is the pixels along a face's edge.  ``stats["shots"]``
    counts shooting elements (hemicubes).
    """
    t0 = time.perf_counter()
    mesh = uniform_mesh(scene, settings)
    t_mesh = time.perf_counter()
    shots = HemicubeShots(scene, mesh, settings)
    t_prep = time.perf_counter()
    stats = dict(shots=0, rays=0, subsources=0, hemicubes=0, emitted_power_w=shots.emitted, residual=0.0,
                 converged=True, visibility="hemicube", hemicube_resolution=shots.R)
    if mesh.n_elements == 0 or shots.emitted <= 0.0:
        _finish_stats(stats, mesh, t0, t_mesh, t_prep, time.perf_counter(), "hemicube")
        return Solution(mesh=mesh, radiosity=mesh.vertex_emission.copy(), settings=settings, stats=stats)
    loop = progressive(shots, settings.tolerance, settings.max_shots, progress=progress, observer=observer)
    check_radiosity(shots.element_radiosity)
    stats.update(loop, hemicubes=loop["shots"], time_receive_s=time.perf_counter() - t_prep)
    _finish_stats(stats, mesh, t0, t_mesh, t_prep, time.perf_counter(), "hemicube")
    sol = Solution(mesh=mesh, radiosity=shots.radiosity(), settings=settings, stats=stats)
    sol.element_radiosity = shots.element_radiosity  # the method's own unknowns, for diagnostics
    return sol


# ------------------------------------------------------------------ wallace
def disk_cut(mesh: ReceiverMesh, patch: int, disks: int) -> np.ndarray:
    """Nodes of the patch's bisection trees standing for ``disks`` disks: the largest node is split
    until there are at least ``disks`` nodes or only elements are left (so nodes are of near-equal
    area, evenly placed).  Returns int32 node ids."""
    heap = [(-float(mesh.node_area[r]), int(r)) for r in mesh.patch_roots[patch]]
    heapq.heapify(heap)
    leaves = []
    while heap and len(heap) + len(leaves) < disks:
        a, n = heapq.heappop(heap)
        c = int(mesh.node_child_count[n])
        if c == 0:
            leaves.append(n)
            continue
        s = int(mesh.node_child_start[n])
        for j in range(c):
            ch = int(mesh.node_children[s + j])
            heapq.heappush(heap, (-float(mesh.node_area[ch]), ch))
    return np.array(sorted([n for _, n in heap] + leaves), np.int32)


class WallaceShots(Shots):
    """Ray-traced vertex radiosity, each shot's patch cut into disks (see :func:`solve_wallace`)."""

    def __init__(self, mesh: ReceiverMesh, bsp, settings, disks: int | None):
        self.mesh, self.bsp, self.settings, self.disks = mesh, bsp, settings, disks
        V = mesh.n_vertices
        self.unshot = mesh.element_emission.copy()
        self.received = np.zeros((V, 3))
        self.d_rad = np.zeros((V, 3))
        self.f_total = np.zeros(V)
        self.rays = np.zeros(V, np.int64)
        self.node_u = np.zeros((mesh.node_area.shape[0], 3))
        self.subs = np.empty(max(1, mesh.node_area.shape[0]), np.int32)
        self.lum = LUMINANCE.copy()
        self.patch_start = mesh.patch_leaf_start.astype(np.int64)
        self.elem_power = mesh.element_area * (self.unshot @ self.lum)
        self.emitted = float(self.elem_power.sum())
        self.max_power = settings.max_subsource_power * self.emitted
        self.cuts = {}
        self.total_rays = self.total_subs = 0
        self._patch_power = None

    def residual(self) -> float:
        if self.emitted <= 0:
            return 0.0
        self._patch_power = np.add.reduceat(self.elem_power, self.patch_start)
        return float(self._patch_power.sum()) / self.emitted

    def next(self, remaining: int):
        return int(np.argmax(self._patch_power))

    def shoot(self, p: int) -> int:
        mesh, settings, bsp, node_u = self.mesh, self.settings, self.bsp, self.node_u
        ns, ne = int(mesh.patch_node_start[p]), int(mesh.patch_node_stop[p])
        node_unshot(ns, ne, mesh.node_leaf_start, mesh.node_leaf_stop, mesh.element_area, self.unshot, mesh.node_area,
                    node_u)
        if self.disks is None:
            k = select_subsources(mesh.patch_roots[p], mesh.node_area, mesh.node_edge, node_u,
                                  mesh.node_child_start, mesh.node_child_count, mesh.node_children,
                                  self.lum, self.max_power, settings.max_subsource_edge, self.subs)
            cut = self.subs[:k].copy()
        else:
            if p not in self.cuts:
                self.cuts[p] = disk_cut(mesh, p, int(self.disks))
            cut = self.cuts[p]
        wallace_shoot(mesh.vertex_sample, mesh.vertex_normal, mesh.vertex_reflectance, mesh.vertex_receiver,
                      np.ascontiguousarray(mesh.node_centroid[cut]), np.ascontiguousarray(mesh.node_normal[cut]),
                      np.ascontiguousarray(mesh.node_area[cut]), np.ascontiguousarray(node_u[cut]),
                      settings.ray_epsilon,
                      bsp.node_plane, bsp.node_front, bsp.node_back, bsp.node_first, bsp.node_count, bsp.node_tris,
                      bsp.v0, bsp.e1, bsp.e2, self.d_rad, self.f_total, self.rays)
        l0, l1 = int(mesh.patch_leaf_start[p]), int(mesh.patch_leaf_stop[p])
        self.unshot[l0:l1] = 0.0
        gather_to_elements(mesh.element_vertices, self.d_rad, self.unshot)
        self.received += self.d_rad
        self.elem_power = mesh.element_area * (self.unshot @ self.lum)
        self.total_rays += int(self.rays.sum())
        self.total_subs += int(cut.shape[0])
        return 1

    def radiosity(self) -> np.ndarray:
        return self.mesh.vertex_emission + self.received


def solve_wallace(scene: Scene, settings, *, disks: int | None = None, progress=None, observer=None):
    """Wallace et al.'s ray-traced vertex radiosity with disk form factors (thesis Eq. 4/5).

    Progressive shooting of patches (face sides) as in the hybrid; each shot
    cuts the patch into disks: with ``disks = N`` about N near-equal nodes of
    its bisection tree (:func:`disk_cut`, Fig. 3.9's evenly placed disks);
    with ``disks=None`` (the CLI) the subsources the §3.4 guidelines give
    (``max_subsource_power``, ``max_subsource_edge``, aspect), as the hybrid.
    Each disk: centroid, area and the mean unshot radiosity of its elements.
    """
    if disks is not None and not (isinstance(disks, (int, np.integer)) and disks >= 1):
        raise SolverError(f"disks must be an integer >= 1, got {disks!r}")
    t0 = time.perf_counter()
    mesh = uniform_mesh(scene, settings)
    t_mesh = time.perf_counter()
    bsp = build_occluders(scene, settings.bsp_seed)
    t_prep = time.perf_counter()
    shots = WallaceShots(mesh, bsp, settings, disks)
    stats = dict(shots=0, rays=0, subsources=0, emitted_power_w=shots.emitted, residual=0.0, converged=True,
                 visibility="rays", disks=disks if disks is not None else "guidelines")
    if mesh.n_elements == 0 or shots.emitted <= 0.0:
        _finish_stats(stats, mesh, t0, t_mesh, t_prep, time.perf_counter(), "wallace")
        return Solution(mesh=mesh, radiosity=mesh.vertex_emission.copy(), settings=settings, stats=stats)
    loop = progressive(shots, settings.tolerance, settings.max_shots, progress=progress, observer=observer)
    check_radiosity(shots.received)
    stats.update(loop, rays=shots.total_rays, subsources=shots.total_subs,
                 time_receive_s=time.perf_counter() - t_prep, bsp_nodes=int(bsp.n_nodes),
                 occluder_triangles=int(bsp.v0.shape[0]))
    _finish_stats(stats, mesh, t0, t_mesh, t_prep, time.perf_counter(), "wallace")
    return Solution(mesh=mesh, radiosity=shots.radiosity(), settings=settings, stats=stats)


def wallace_vertex_form_factors(scene: Scene, mesh: ReceiverMesh, settings, patch: int, disks: int | None = None):
    """(V,) point form factor of every vertex to ``patch`` as :func:`solve_wallace` uses it (diagnostics, tests)."""
    bsp = build_occluders(scene, settings.bsp_seed)
    ns, ne = int(mesh.patch_node_start[patch]), int(mesh.patch_node_stop[patch])
    node_u = np.zeros((mesh.node_area.shape[0], 3))
    ones = np.ones((mesh.n_elements, 3))
    node_unshot(ns, ne, mesh.node_leaf_start, mesh.node_leaf_stop, mesh.element_area, ones, mesh.node_area, node_u)
    if disks is None:
        subs = np.empty(max(1, mesh.node_area.shape[0]), np.int32)
        total = float(mesh.element_area[mesh.patch_leaf_start[patch]:mesh.patch_leaf_stop[patch]].sum())
        k = select_subsources(mesh.patch_roots[patch], mesh.node_area, mesh.node_edge, node_u,
                              mesh.node_child_start, mesh.node_child_count, mesh.node_children, LUMINANCE,
                              settings.max_subsource_power * total, settings.max_subsource_edge, subs)
        cut = subs[:k].copy()
    else:
        cut = disk_cut(mesh, patch, int(disks))
    V = mesh.n_vertices
    d_rad, f, rays = np.zeros((V, 3)), np.zeros(V), np.zeros(V, np.int64)
    wallace_shoot(mesh.vertex_sample, mesh.vertex_normal, np.ones((V, 3)), np.ones(V, np.bool_),
                  np.ascontiguousarray(mesh.node_centroid[cut]), np.ascontiguousarray(mesh.node_normal[cut]),
                  np.ascontiguousarray(mesh.node_area[cut]), np.ascontiguousarray(node_u[cut]), settings.ray_epsilon,
                  bsp.node_plane, bsp.node_front, bsp.node_back, bsp.node_first, bsp.node_count, bsp.node_tris,
                  bsp.v0, bsp.e1, bsp.e2, d_rad, f, rays)
    return f


#: the whole-solver methods, by ``Settings.method``
SOLVERS = {"hemicube": solve_hemicube, "wallace": solve_wallace}
