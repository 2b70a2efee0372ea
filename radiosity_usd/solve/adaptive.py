"""Adaptive subdivision of receivers along shadow boundaries (thesis ch. 5 and §6.4).

The mesh starts coarse; every shot classifies vertices lit / penumbra / umbra
against the shooting patch's shadow volumes (:mod:`radiosity_usd.shadow_volumes`),
gives lit vertices Baum's analytic form factor, umbra vertices nothing and
penumbra vertices the form factor times the visible fraction (sampled, §5.5,
or exact), then refines by conforming longest-edge bisection the elements whose
radiosity is not linear to a tolerance or which hide a penumbra between their
vertices, bounded by the area threshold (§6.4).  New vertices replay the
recorded shots.  See ``docs/adaptive.md``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from ..errors import SolverError
from ..kernels.shadow import PENUMBRA, UMBRA, edge_boundary_splits, patch_form_factors, shoot_sampled, triangles_meet_volumes
from ..kernels.shoot import node_unshot, select_subsources
from ..accel import build_occluders
from ..meshing import LUMINANCE, ReceiverMesh, face_max_edges, meshed_forest
from ..scene import FACE_KIND_SURFACE, Scene
from ..shadow_volumes import VolumeSet, classify, convex_hull_polygon, face_polygon, occluder_polygons, source_volumes
from .loop import Shots, Solution, check_radiosity, progressive
from .receivers import forest_mesh

def lattice_samples(m: int) -> np.ndarray:
    """(m, 3) barycentric coordinates of m evenly spread points on a triangle: a
    rank-1 (Fibonacci-like) lattice on the unit square, folded onto the triangle."""
    g = (math.sqrt(5.0) - 1.0) / 2.0
    i = np.arange(m)
    u = (i + 0.5) / m
    v = np.mod(0.5 / m + i * g, 1.0)
    flip = u + v > 1.0
    u = np.where(flip, 1.0 - u, u)
    v = np.where(flip, 1.0 - v, v)
    return np.ascontiguousarray(np.stack([1.0 - u - v, u, v], axis=1))


@dataclass
class AdaptiveOptions:
    """Refinement controls of :func:`solve_adaptive` (see docs/adaptive.md)."""

    tolerance: float = 3e-7
    """Refine an element while its radiosity at the midpoint of its longest edge
    differs from the linear interpolation of the edge's ends (the change of the
    gradient, luminance) by so much that deviation x element area exceeds this
    fraction of (largest radiosity so far x receiving area): an element's share
    of the L1 error between vertices (``area_weighted``)."""
    change_tolerance: float | None = None
    """If set, also refine penumbra elements while the change of radiosity
    across them exceeds this fraction of the largest radiosity."""
    min_area: float | None = None
    """Smallest element area (m^2); default ``Settings.area_threshold``, else
    (1e-3 x scene diagonal)^2."""
    samples: int = 89
    """Sample points per subsource for penumbra vertices (§5.5)."""
    coarse_samples: int = 9
    """Sample points for shots that carry less than ``dense_power`` of the emitted
    power (secondary shots: soft shadows, many penumbra vertices)."""
    dense_power: float = 0.02
    area_weighted: bool = True
    """Compare deviation x element area with tolerance x largest radiosity x
    receiving area (equidistributes the L1 error); False: the deviation alone."""
    boundary_split: float | None = 0.25
    """Edges that the dense shots' shadow boundaries cross are split at the crossing
    (a facet of a penumbra or umbra volume) instead of at their midpoint, if it
    leaves at least this share of the edge on either side (the crossing nearest
    the midpoint): element edges come to lie along the shadow lines, where the
    radiosity's gradient jumps, so linear interpolation need not resolve the
    jump with small elements (discontinuity meshing).  ``None``: midpoints only."""
    max_rounds: int = 40
    """Refinement rounds per shot."""
    max_elements: int = 2_000_000


@dataclass
class _Shot:
    sub_pts: np.ndarray
    sub_nrm: np.ndarray
    sub_u: np.ndarray
    vols: VolumeSet
    samples: np.ndarray
    exact: bool = False
    """Penumbra vertices get the exact visible part of each subsource
    (radiosity_usd/kernels/shadow_clip.py) instead of the sampled fraction."""


def _replay(shots, pts, nrm, rho, recv, samples, eps_len, eps, bsp, chunk=64):
    """What points receive from recorded shots (reflectance applied); (n, 3), rays.
    Each shot uses its own sample points (``samples`` is unused, kept for the signature)."""
    out = np.zeros((pts.shape[0], 3))
    rays = 0
    i = 0
    while i < len(shots):
        j = i
        while (j < len(shots) and j - i < chunk and shots[j].samples is shots[i].samples
               and shots[j].exact == shots[i].exact):
            j += 1
        o, r = _replay_group(shots[i:j], pts, nrm, rho, recv, shots[i].samples, eps_len, eps, bsp, shots[i].exact)
        out += o
        rays += r
        i = j
    return out, rays


def _replay_group(shots, pts, nrm, rho, recv, samples, eps_len, eps, bsp, exact=False, chunk=64):
    n = pts.shape[0]
    out = np.zeros((n, 3))
    total_rays = 0
    if n == 0 or not shots:
        return out, 0
    pts = np.ascontiguousarray(pts)
    nrm = np.ascontiguousarray(nrm)
    rho = np.ascontiguousarray(rho)
    recv = np.ascontiguousarray(recv)
    d = np.zeros((n, 3))
    rays = np.zeros(n, np.int64)
    for c0 in range(0, len(shots), chunk):
        group = shots[c0:c0 + chunk]
        cls = np.ascontiguousarray(classify(pts, [s.vols for s in group], eps))
        sub_shot = np.concatenate([np.full(s.sub_pts.shape[0], k, np.int32) for k, s in enumerate(group)])
        sp = np.ascontiguousarray(np.concatenate([s.sub_pts for s in group]))
        sn = np.ascontiguousarray(np.concatenate([s.sub_nrm for s in group]))
        su = np.ascontiguousarray(np.concatenate([s.sub_u for s in group]))
        shoot_sampled(pts, nrm, rho, recv, cls, sub_shot, sp, sn, su, samples, eps_len, *bsp.packed(),
                      exact, d, rays)
        out += d
        total_rays += int(rays.sum())
    return out, total_rays


def _vertex_keys(mesh: ReceiverMesh, n_faces: int):
    corner_v = mesh.element_vertices.reshape(-1).astype(np.int64)
    face = np.repeat(mesh.element_face.astype(np.int64), 3)
    side = np.repeat(mesh.element_side.astype(np.int64), 3)
    point = mesh.vertex_point.astype(np.int64)[corner_v]
    return (point * n_faces + face) * 2 + side, corner_v


def _map_vertices(old: ReceiverMesh, new: ReceiverMesh, n_faces: int):
    """(V_new,) old vertex id of each new vertex (same point, face and side), -1 if new."""
    ok, ov = _vertex_keys(old, n_faces)
    order = np.argsort(ok, kind="stable")
    ok, ov = ok[order], ov[order]
    nk, nv = _vertex_keys(new, n_faces)
    pos = np.minimum(np.searchsorted(ok, nk), max(ok.size - 1, 0))
    found = ok[pos] == nk if ok.size else np.zeros(nk.size, bool)
    vmap = np.full(new.n_vertices, -1, np.int64)
    vmap[nv[found]] = ov[pos[found]]
    return vmap


class AdaptiveShots(Shots):
    """The hybrid's shots on a mesh refined while it shoots (see module doc)."""

    def __init__(self, scene: Scene, settings, opts: AdaptiveOptions, min_area: float):
        self.scene, self.settings, self.opts = scene, settings, opts
        diag = scene.scene_diagonal() or 1.0
        self.eps = 1e-9 * diag
        self.eps_len = settings.ray_epsilon
        self.samples = lattice_samples(int(opts.samples))
        self.coarse = lattice_samples(max(1, int(opts.coarse_samples)))
        h_face = face_max_edges(scene, settings.max_edge, max_subsource_power=settings.max_subsource_power,
                                min_area=settings.area_threshold)
        self.fo = fo = meshed_forest(scene, h_face)
        self.mesh = mesh = forest_mesh(scene, fo, settings.crease_angle)
        self.bsp = build_occluders(scene, settings.bsp_seed)
        self.polys, self.poly_face = occluder_polygons(scene)
        emis_face = math.pi * scene.face_emission
        # unshot radiosity per forest node and side; children inherit their parent's
        self.u_raw = np.repeat(emis_face[fo.node_face][:, None, :], 2, axis=1)
        self.face_min_area = np.where(np.isnan(scene.face_min_area), min_area, scene.face_min_area)
        self.lum = LUMINANCE.copy()
        self.received = np.zeros((mesh.n_vertices, 3))
        self.shots: list[_Shot] = []
        self.face_vols: dict[int, VolumeSet] = {}
        self.stats = dict(shots=0, rays=0, subsources=0, residual=0.0, converged=True, visibility="sampled",
                          subdivision="adaptive", refinement_rounds=0, replayed_vertices=0)
        unshot = self.u_raw[mesh.element_raw, mesh.element_side]
        self.emitted = float((mesh.element_area * (unshot @ self.lum)).sum())
        self.max_power = settings.max_subsource_power * self.emitted
        self.subs = np.empty(max(1, mesh.node_area.shape[0]), np.int32)
        self.total_rays = 0
        self.t_refine = 0.0
        self._patch_power = None

    def residual(self) -> float:
        mesh = self.mesh
        if mesh.n_elements == 0 or self.emitted <= 0:
            return 0.0
        unshot = self.u_raw[mesh.element_raw, mesh.element_side]
        elem_power = mesh.element_area * (unshot @ self.lum)
        self._patch_power = np.add.reduceat(elem_power, mesh.patch_leaf_start.astype(np.int64))
        return float(self._patch_power.sum()) / self.emitted

    def next(self, remaining: int):
        return int(np.argmax(self._patch_power))

    def radiosity(self) -> np.ndarray:
        return self.mesh.vertex_emission + self.received

    def _replay(self, shots, pts, nrm, rho, recv):
        return _replay(shots, pts, nrm, rho, recv, self.samples, self.eps_len, self.eps, self.bsp)

    def shoot(self, p: int) -> int:
        scene, settings, opts, lum, fo = self.scene, self.settings, self.opts, self.lum, self.fo
        mesh, stats, eps = self.mesh, self.stats, self.eps
        patch_power = self._patch_power
        unshot = self.u_raw[mesh.element_raw, mesh.element_side]
        ns, ne = int(mesh.patch_node_start[p]), int(mesh.patch_node_stop[p])
        node_u = np.zeros((mesh.node_area.shape[0], 3))
        node_unshot(ns, ne, mesh.node_leaf_start, mesh.node_leaf_stop, mesh.element_area, unshot, mesh.node_area, node_u)
        if self.subs.shape[0] < mesh.node_area.shape[0]:
            self.subs = np.empty(mesh.node_area.shape[0], np.int32)
        subs = self.subs
        k = select_subsources(mesh.patch_roots[p], mesh.node_area, mesh.node_edge, node_u,
                              mesh.node_child_start, mesh.node_child_count, mesh.node_children,
                              lum, self.max_power, settings.max_subsource_edge, subs)
        sel = subs[:k].copy()
        face = int(mesh.patch_face[p])
        vols = self.face_vols.get(face)
        if vols is None:  # a face's volumes depend on the face alone: once per face
            vols = self.face_vols[face] = source_volumes(
                self.polys, self.poly_face, convex_hull_polygon(face_polygon(scene, face)), face, eps)
        dense = float(patch_power[p]) >= opts.dense_power * self.emitted
        shot = _Shot(np.ascontiguousarray(mesh.node_points[sel]), np.ascontiguousarray(mesh.node_normal[sel]),
                     np.ascontiguousarray(node_u[sel]), vols, self.samples if dense else self.coarse,
                     exact=dense and settings.penumbra == "exact")
        d_rad, r = self._replay([shot], mesh.vertex_sample, mesh.vertex_normal, mesh.vertex_reflectance,
                                mesh.vertex_receiver)
        self.total_rays += r
        received = self.received
        # ---------------------------------------------------------- refinement rounds
        t1 = time.perf_counter()
        tested = np.zeros(fo.n_nodes, bool)
        split_at = _boundary_splitter(vols, opts.boundary_split, eps) if dense else None
        # the shot brings at most rho u_max anywhere (form factors sum to at most 1), so an
        # element's deviation and its hidden shadow are at most that: if twice that times
        # the largest element area is within the tolerance, no round can split anything
        bound = float(lum @ (mesh.vertex_reflectance.max(axis=0, initial=0.0) * shot.sub_u.max(axis=0, initial=0.0)))
        a_max = float(mesh.element_area.max(initial=0.0))
        for _round in range(opts.max_rounds):
            scale = float(np.max(((received + d_rad) @ lum)[mesh.vertex_receiver], initial=0.0))
            if scale <= 0 or mesh.n_elements >= opts.max_elements:
                break
            receiving_area = _receiving_area(mesh, scene)
            if (opts.area_weighted and settings.form_factor_threshold is None
                    and 2.0 * bound * a_max <= opts.tolerance * scale * receiving_area):
                break
            mark = _mark(mesh, scene, shot, d_rad, tested, self.face_min_area, scale, receiving_area, opts,
                         self.samples, self.eps_len, eps, self.bsp, settings.form_factor_threshold)
            if mark is None:
                break
            raw_marked, raw_ok = mark
            tested[raw_ok] = True
            if raw_marked.size == 0:
                break
            need = np.isin(fo.cur_node, raw_marked)
            n_old = fo.n_nodes
            fo.refine_marked(need, split_at)
            par = fo.node_parent
            new = np.arange(n_old, fo.n_nodes)
            u_raw = np.concatenate([self.u_raw, np.zeros((new.size, 2, 3))])
            for _ in range(3):  # a round nests at most two levels
                u_raw[new] = u_raw[par[new]]
            self.u_raw = u_raw
            tested = np.concatenate([tested, np.zeros(new.size, bool)])
            old = mesh
            mesh = self.mesh = forest_mesh(scene, fo, settings.crease_angle)
            vmap = _map_vertices(old, mesh, scene.n_faces)
            keep = vmap >= 0
            # a boundary vertex's sample point moves as its elements shrink: evaluate it again
            keep[keep] = np.all(mesh.vertex_sample[keep] == old.vertex_sample[vmap[keep]], axis=1)
            rec_new = np.zeros((mesh.n_vertices, 3))
            d_new = np.zeros((mesh.n_vertices, 3))
            rec_new[keep] = received[vmap[keep]]
            d_new[keep] = d_rad[vmap[keep]]
            fresh = np.nonzero(~keep)[0]
            if fresh.size:
                args = (mesh.vertex_sample[fresh], mesh.vertex_normal[fresh], mesh.vertex_reflectance[fresh],
                        mesh.vertex_receiver[fresh])
                old_part, r1 = self._replay(self.shots, *args)
                cur_part, r2 = self._replay([shot], *args)
                rec_new[fresh] = old_part
                d_new[fresh] = cur_part
                self.total_rays += r1 + r2
                stats["replayed_vertices"] += int(fresh.size)
            received, d_rad = rec_new, d_new
            stats["refinement_rounds"] += 1
        self.t_refine += time.perf_counter() - t1
        # ---------------------------------------------------------- bookkeeping of the shot
        self.shots.append(shot)
        patch_leaves = (mesh.element_face == face) & (mesh.element_side == mesh.patch_side[p])
        self.u_raw[mesh.element_raw[patch_leaves], mesh.element_side[patch_leaves]] = 0.0
        gain = d_rad[mesh.element_vertices].mean(axis=1)
        np.add.at(self.u_raw, (mesh.element_raw, mesh.element_side), gain)
        self.received = received + d_rad
        stats["shots"] += 1
        stats["subsources"] += k
        return 1


def solve_adaptive(scene: Scene, settings, *, options: AdaptiveOptions | None = None, progress=None, observer=None):
    """Progressive refinement on a mesh refined along shadow boundaries and radiosity gradients.

    ``settings``: :class:`radiosity_usd.settings.Settings` (``max_edge`` is the
    coarse starting edge).  Returns a :class:`radiosity_usd.solve.loop.Solution`.
    """
    opts = options or AdaptiveOptions()
    settings = settings.resolved(scene)
    t0 = time.perf_counter()
    diag = scene.scene_diagonal() or 1.0
    min_area = opts.min_area if opts.min_area is not None else (
        settings.area_threshold if settings.area_threshold is not None else (1e-3 * diag) ** 2)
    if not (min_area > 0 and math.isfinite(min_area)):
        raise SolverError(f"adaptive subdivision needs a positive minimum element area, got {min_area!r}")
    if opts.samples < 1:
        raise SolverError(f"adaptive subdivision needs at least one sample per subsource, got {opts.samples!r}")
    if opts.boundary_split is not None and not (0.0 < opts.boundary_split <= 0.5):
        raise SolverError(f"boundary_split must be in (0, 0.5], got {opts.boundary_split!r}")
    shots = AdaptiveShots(scene, settings, opts, min_area)
    stats = shots.stats
    stats["emitted_power_w"] = shots.emitted
    if shots.mesh.n_elements == 0 or shots.emitted <= 0:
        return Solution(mesh=shots.mesh, radiosity=shots.mesh.vertex_emission.copy(), settings=settings, stats=stats)
    loop = progressive(shots, settings.tolerance, settings.max_shots, progress=progress, observer=observer)
    check_radiosity(shots.received)
    mesh, bsp = shots.mesh, shots.bsp
    stats.update(converged=loop["converged"], rays=shots.total_rays, residual=loop["residual"],
                 vertices=mesh.n_vertices, elements=mesh.n_elements,
                 time_refine_s=shots.t_refine, time_shoot_s=time.perf_counter() - t0, time_mesh_s=0.0, time_bsp_s=0.0,
                 bsp_nodes=int(bsp.n_nodes), bsp_references=int(bsp.n_references),
                 occluder_triangles=int(bsp.v0.shape[0]), min_element_area=float(min_area))
    return Solution(mesh=mesh, radiosity=shots.radiosity(), settings=settings, stats=stats)


def _boundary_splitter(vols: VolumeSet, t_lo, eps):
    """``split_at(pa, pb)`` for :meth:`radiosity_usd.meshing.Forest.refine_marked`:
    the parameters of the edges' crossings with the facets of the shot's penumbra
    and umbra volumes (``edge_boundary_splits``), or None if there is nothing to cross."""
    if t_lo is None or vols.n_penumbra + vols.n_umbra == 0:
        return None
    planes = np.ascontiguousarray(np.concatenate([vols.pen_planes, vols.umb_planes]))
    start = np.concatenate([vols.pen_start, vols.umb_start + vols.pen_planes.shape[0]]).astype(np.int64)
    count = np.concatenate([vols.pen_count, vols.umb_count]).astype(np.int64)

    def split_at(pa, pb):
        t = np.full(pa.shape[0], 0.5)
        edge_boundary_splits(np.ascontiguousarray(pa, dtype=np.float64), np.ascontiguousarray(pb, dtype=np.float64),
                             planes, start, count, float(t_lo), eps, t)
        return t

    return split_at


def element_patch_form_factors(cen, nrm, recv_nrm, area, shot):
    """Unoccluded form factor from the shot's patch (the union of its subsource
    triangles, area A) to elements of centroids ``cen``, unit normals ``nrm``
    (turned to face ``recv_nrm``, a vertex normal of each) and areas ``area``:
    F(patch -> e) = F(c -> patch) a / A by reciprocity, F(c -> patch) by Baum's
    formula (thesis §6.4's form factor "between two surfaces", the source taken
    as wholly visible)."""
    side = np.sign(np.einsum("ij,ij->i", nrm, recv_nrm))
    nrm = np.ascontiguousarray(nrm * np.where(side == 0, 1.0, side)[:, None])
    sub = shot.sub_pts
    src_area = 0.5 * float(np.linalg.norm(np.cross(sub[:, 1] - sub[:, 0], sub[:, 2] - sub[:, 0]), axis=1).sum())
    f = np.zeros(cen.shape[0])
    if src_area <= 0 or cen.shape[0] == 0:
        return f
    patch_form_factors(np.ascontiguousarray(cen), nrm, np.ascontiguousarray(sub), np.ascontiguousarray(shot.sub_nrm), f)
    return f * area / src_area


def _receiving_area(mesh, scene):
    """Area of the elements that receive and reflect (surfaces, not black)."""
    ev = mesh.element_vertices
    recv_el = mesh.vertex_receiver[ev[:, 0]] & (scene.face_kind[mesh.element_face] == FACE_KIND_SURFACE)
    recv_el &= (mesh.vertex_reflectance[ev[:, 0]] @ LUMINANCE) > 0.0
    return float(mesh.element_area[recv_el].sum())


def _mark(mesh, scene, shot, d_rad, tested, face_min_area, scale, receiving_area, opts, samples, eps_len, eps,
          bsp, ff_threshold=None):
    """Elements to split in this round: (raw ids to split, raw ids that passed).
    ``receiving_area``: :func:`_receiving_area` of the mesh.
    With ``ff_threshold`` (thesis §6.4) also those whose form factor from the
    shooting patch exceeds it (:func:`element_patch_form_factors`)."""
    ev = mesh.element_vertices
    raw = mesh.element_raw
    cand = mesh.vertex_receiver[ev[:, 0]] & ~tested[raw] & (mesh.element_area >= 2.0 * face_min_area[mesh.element_face])
    cand &= scene.face_kind[mesh.element_face] == FACE_KIND_SURFACE
    cand &= (mesh.vertex_reflectance[ev[:, 0]] @ LUMINANCE) > 0.0  # black surfaces stay coarse
    ci = np.nonzero(cand)[0]
    if ci.size == 0:
        return None
    dl = d_rad @ LUMINANCE
    P = mesh.ref_points[mesh.vertex_point[ev[ci]]]  # (C, 3, 3)
    L = np.stack([np.linalg.norm(P[:, 1] - P[:, 0], axis=1), np.linalg.norm(P[:, 2] - P[:, 1], axis=1),
                  np.linalg.norm(P[:, 0] - P[:, 2], axis=1)], axis=1)
    top = L.max(axis=1)
    j = np.argmax(L >= (top * (1.0 - 1e-9))[:, None], axis=1)
    rows = np.arange(ci.size)
    va = ev[ci, j]
    vb = ev[ci, (j + 1) % 3]
    mid = 0.5 * (P[rows, j] + P[rows, (j + 1) % 3])
    cen = P.mean(axis=1)
    mid = mid + (cen - mid) * 1e-4
    nrm = np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1), 1e-300)[:, None]
    rho = mesh.vertex_reflectance[ev[ci, 0]]
    dm, _ = _replay([shot], mid, nrm, rho, np.ones(ci.size, np.bool_), samples, eps_len, eps, bsp)
    dev = np.abs(dm @ LUMINANCE - 0.5 * (dl[va] + dl[vb]))
    if opts.area_weighted:
        # the element's share of the L1 error: deviation times area, against the
        # tolerance times the largest radiosity times the receiving area
        split = dev * mesh.element_area[ci] > opts.tolerance * scale * receiving_area
    else:
        split = dev > opts.tolerance * scale
    vcls = classify(mesh.vertex_sample[ev[ci]].reshape(-1, 3), shot.vols, eps).reshape(-1, 3)
    any_pen = (vcls == PENUMBRA).any(axis=1)
    if opts.change_tolerance is not None:
        change = dl[ev[ci]].max(axis=1) - dl[ev[ci]].min(axis=1)
        split |= any_pen & (change > opts.change_tolerance * scale)
    if ff_threshold is not None:
        f_patch = element_patch_form_factors(cen, nrm, mesh.vertex_normal[ev[ci, 0]], mesh.element_area[ci], shot)
        split |= f_patch > ff_threshold
    # a penumbra hidden between the vertices (none of them in it) is found by
    # clipping the element with the penumbra volumes; it can change the element's
    # values by at most what the shot brings there (twice its vertices' largest, a
    # margin for the variation inside), so weak shots' hidden shadows are left alone
    reach = 2.0 * dl[ev[ci]].max(axis=1) * mesh.element_area[ci]
    hide = ~split & ~any_pen & ~(vcls == UMBRA).all(axis=1)
    if opts.area_weighted:
        hide &= reach > opts.tolerance * scale * receiving_area
    if hide.any() and shot.vols.n_penumbra:
        hi = np.nonzero(hide)[0]
        meets = np.zeros(hi.size, np.bool_)
        v = shot.vols
        triangles_meet_volumes(np.ascontiguousarray(P[hi]), v.pen_planes, v.pen_start, v.pen_count,
                               1e-9 * float(mesh.element_area.max()), eps, meets)
        split[hi[meets]] = True
    return raw[ci[split]], raw[ci[~split]]
