"""Progressive refinement radiosity (Cohen, Chen, Wallace & Greenberg 1988; thesis ch. 2 and 4).

State lives at two levels:

* vertices hold the radiosity ``B_v = E_v + R_v`` (W m^-2, RGB): self-emission
  plus everything received and reflected so far;
* elements hold their *unshot* radiosity ``U_e``, initially their emission.

A shot takes the patch (face side) with the most unshot power, cuts it into
subsources, and adds to every receiving vertex

    dR_v = rho_v * sum_s F(v -> s) * V(s, v) * U_s

(Baum's analytic F, a BSP ray for V, ``U_s`` the area-weighted mean of the
subsource's elements).  The patch's unshot radiosity is then zero and every
element gains the mean ``dR`` of its three vertices.  At convergence this is
the fixed point of ``R = rho F (E + P R)``, where ``P`` averages vertex values
over elements: the same linear system a dense solve would give for these form
factors (tests/test_solver.py checks that).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..accel import BSPTree, ConvexParts, build_occluders, occluder_faces
from ..errors import SolverError
from ..kernels.hemicube import PRETEST_CANDIDATES, hemicube_frame, render_item_buffers
from ..kernels.shoot import (MAX_VIS, NEAR_FIELD_CONTACT, NEAR_FIELD_ERROR, NEAR_FIELD_MAX, PENUMBRA_BISECT,
                             PENUMBRA_MAX_DEPTH, PENUMBRA_REACH, clip_penumbrae, count_front,
                             flag_hidden_sources, gather_blocks, gather_to_corners,
                             leaf_linear_field, node_near_field, node_ray_origins, node_unshot, record_blocks,
                             record_rows, refine_penumbrae, row_lengths, select_subsources, shoot, shoot_hemicubes,
                             shoot_rows, vis_weights)
from ..memory import shot_rows_budget
from ..meshing import LUMINANCE, ReceiverMesh
from ..settings import VISIBILITY_METHODS, Settings
from .loop import Shots, Solution, check_radiosity, progressive
from .receivers import uniform_mesh


#: memory for the hemicubes of one batch (bytes; the hemicube method's batches too)
HEMICUBE_BATCH_BYTES = 64 << 20

#: memory the recorded rows of repeated shots may take (bytes, 13 per entry):
#: :class:`ShotRows`
SHOT_ROWS_BYTES = 256 << 20

#: vertices per block of a recording in one walk (:meth:`ShotRows._record_once`), and
#: the room per vertex of a block's first slice beyond the recorded cut's nodes
RECORD_BLOCK = 64
RECORD_ROOM = 64

#: a patch's shots are recorded from its shot with this many before it on
#: (:class:`ShotRows`; a recording casts about four times a shot's rays)
RECORD_AFTER = 1

#: exact penumbrae of a light that sends the same everywhere are clipped on its
#: root triangles, not its subsources (the clip is exact whatever the piece;
#: fewer, larger pieces meet each occluder fewer times)
CLIP_WHOLE_LIGHTS = True

#: exact penumbrae skip the triangles of convex parts hidden behind the part's
#: faces towards the vertex (:func:`radiosity_usd.kernels.shadow_clip.cull_hidden`)
CULL_HIDDEN = True

#: the mark of a vertex whose subsources' centre rays agree while some occluder hides part
#: of the light (:func:`flag_hidden_sources`); 2 and up: every subsource of its walk is
#: on the shadow's edge (``refine_penumbrae``)
HIDDEN_MARK = 2

#: the pre-test never calls a vertex invisible while its own polygon is in a
#: pixel within this radius of its own (thesis §4.1: the 8 neighbours)
HEMICUBE_INVISIBLE_RADIUS = 1


class ShotRows:
    """The recorded shots of patches that shoot again and again (rays mode, reflectors).

    Progressive refinement shoots the large patches of a scene many times: every
    small patch's shot sends them light to send on (the scale room's walls and
    floor shoot 50 to 190 times each and took 94 % of its shooting).  Their cut
    into subsources, their form factors and their visibility stay the same from
    one shot to the next; only the unshot radiosity changes.  The shot of a patch
    that shot ``RECORD_AFTER`` times before is recorded (:func:`record_rows`): for
    every vertex, every node it receives from whole, that node's form factor and
    which of its ``VIS_DEPTH``-levels-down descendants' centroids the vertex sees,
    one ray each.  That shot and the patch's later ones are then a sparse product
    (:func:`shoot_rows`): form factor x the node's unshot radiosity x the share of
    its unshot power on the descendants seen.  So a subsource's visibility
    follows where its power is, as the single ray from its power centroid
    (:func:`node_ray_origins`) does in an unrecorded shot, on four points.
    A recording is of the patch's cut by edge and shape alone (every node, dark or
    not) and serves every shot whose subsources are nodes of it: all shots but
    those whose power cut a node further (``max_subsource_power``), with the near
    fields the patch's nodes got at its first shot (:meth:`HybridShots._near_field`).
    At most ``budget`` bytes are kept (and while recording, at most twice that);
    patches that do not fit shoot as before.  The memory estimate (budget.py) counts
    them (``ROW_BYTES_PER_RECEIVER``), and the budget shrinks when memory is short
    (``memory.shot_rows_budget``).
    """

    def __init__(self, budget: int):
        self.budget = int(budget)
        self.used = 0
        self.peak = 0
        self.rows: dict[int, tuple] = {}
        self.repeated = 0
        self.recorded = 0
        self.rays = 0
        self._geo = self._ones = self._len = None

    def lookup(self, p: int, subs: np.ndarray):
        """The rows of patch ``p`` if they serve a shot cut into ``subs`` (every one a
        node of the recorded cut), else None (and forgotten)."""
        e = self.rows.get(p)
        if e is None:
            return None
        if np.isin(subs, e[3]).all():
            self.repeated += 1
            return e
        self.used -= sum(a.nbytes for a in self.rows.pop(p))
        return None

    def record(self, p: int, mesh: ReceiverMesh, subs: np.ndarray, settings: Settings, near2: np.ndarray,
               lin2: np.ndarray, packed, rays: np.ndarray):
        """Record patch ``p``'s cut by edge and shape (:func:`record_rows`, the rays
        cast into ``rays``) with the nodes' near fields ``near2`` (N,) and their leaves'
        linear fields ``lin2`` (N,, :func:`leaf_linear_field`), and return its
        rows; None, and nothing cast, when that cut does not hold ``subs`` or its rows
        do not fit."""
        if self._geo is None:
            self._geo = np.empty(max(1, mesh.node_area.shape[0]), np.int32)
            self._ones = np.ones((mesh.node_area.shape[0], 3))
            self._len = np.zeros(mesh.n_vertices, np.int64)
        kg = select_subsources(mesh.patch_roots[p], mesh.node_area, mesh.node_edge, self._ones,
                               mesh.node_child_start, mesh.node_child_count, mesh.node_children,
                               LUMINANCE, np.inf, settings.max_subsource_edge, self._geo)
        geo = self._geo[:kg]
        if not np.isin(subs, geo).all():
            return None
        walk = (mesh.vertex_sample, mesh.vertex_normal, mesh.vertex_receiver, mesh.node_points, mesh.node_normal,
                mesh.node_centroid, mesh.node_area, mesh.node_child_start, mesh.node_child_count,
                mesh.node_children, geo, kg, near2, lin2, settings.ray_epsilon)
        V = mesh.n_vertices
        rows = self._record_once(p, walk, packed, rays, V, kg, geo)
        if rows is not False:
            return rows
        row_lengths(*walk, self._len)
        # the recording's full-size rows must fit beside those kept (at most twice
        # the budget together with its kept copy)
        if self.used + 13 * int(self._len.sum()) + 8 * (V + 1) > self.budget:
            return None
        start = np.zeros(V + 1, np.int64)
        np.cumsum(self._len, out=start[1:])
        n = int(start[-1])
        node, ff, vis = np.empty(n, np.int32), np.empty(n), np.empty(n, np.uint8)
        record_rows(*walk, *packed, start, node, ff, vis, rays)
        self.rays += int(rays.sum())
        return self.store(p, start, node, ff, vis, geo)

    def _record_once(self, p, walk, packed, rays, V, kg, geo):
        """The recording in one walk (:func:`record_blocks`): blocks of ``RECORD_BLOCK``
        vertices write their kept entries into slices of room for ``kg + RECORD_ROOM``
        per vertex, a block that overflows is recorded again with four times the room, and
        the slices are gathered into the rows.  The same rows as :func:`record_rows`
        and :meth:`store`.  False when the slices do not fit beside the rows kept (the
        caller then records with the rows' lengths first: nothing kept, rays perhaps
        cast); the rows fit whenever the slices do."""
        block = RECORD_BLOCK
        blocks = np.arange((V + block - 1) // block, dtype=np.int64)
        cap = block * max(1, kg + RECORD_ROOM)
        row_len = np.zeros(V, np.int64)
        parts = []
        slabs = 0  # entries of room in the slices so far (they hold every kept entry in the end)
        while blocks.size:
            slabs += blocks.size * cap
            if self.used + 13 * slabs + 16 * (V + 1) > self.budget:
                return False
            slab = (np.empty(blocks.size * cap, np.int32), np.empty(blocks.size * cap), np.empty(blocks.size * cap, np.uint8))
            fill = np.empty(blocks.size, np.int64)
            record_blocks(*walk, *packed, blocks, block, cap, *slab, row_len, fill, rays)
            parts.append((blocks, cap, fill, slab))
            blocks = blocks[fill < 0]
            cap *= 4
        start = np.zeros(V + 1, np.int64)
        np.cumsum(row_len, out=start[1:])
        n = int(start[-1])
        node, ff, vis = np.empty(n, np.int32), np.empty(n), np.empty(n, np.uint8)
        for b, c, f, sl in parts:
            gather_blocks(b, block, c, f, *sl, start, node, ff, vis)
        self.rays += int(rays.sum())
        e = (start, node, ff, geo.copy(), vis)
        return self._keep(p, e)

    def _keep(self, p: int, e: tuple):
        self.rows[p] = e
        self.used += sum(a.nbytes for a in e)
        self.peak = max(self.peak, self.used)
        self.recorded += 1
        return e

    def store(self, p: int, start: np.ndarray, node: np.ndarray, ff: np.ndarray, vis: np.ndarray,
              subs: np.ndarray):
        """Keep patch ``p``'s rows without the entries the vertex sees nothing of."""
        keep = vis != 0
        cs = np.zeros(len(vis) + 1, np.int64)
        np.cumsum(keep, out=cs[1:])
        return self._keep(p, (cs[start], node[keep], ff[keep], subs.copy(), vis[keep]))


def _csr(owner, face, n_owner):
    nf = int(face.max(initial=0)) + 1
    key = np.unique(owner * nf + face)
    counts = np.bincount(key // nf, minlength=n_owner)
    stop = np.cumsum(counts)
    return stop - counts, stop, (key % nf).astype(np.int32)


def vertex_faces(mesh: ReceiverMesh):
    """The polygons of each vertex in the §4.1 pre-test, two CSR sets
    ``(start, stop, faces)`` indexed by vertex:

    * own: the scene faces of the vertex's elements (its sample point lies on
      them): "visible" needs these in every pixel around the vertex;
    * point: every face touching the vertex's point, also across creases
      (where it is split into several vertices) and across meshes (refined
      points at bit-identical positions are one point here): the pixels
      around a vertex may show any of them, so none may count as an occluder.
      Not all of them are safe for "visible": a table leg touching the
      slab's bottom hides the slab's corner vertex.
    """
    V = mesh.n_vertices
    if V == 0:
        z = np.zeros(0, np.int64)
        return (z, z, np.zeros(0, np.int32)), (z, z, np.zeros(0, np.int32))
    ev = mesh.element_vertices.reshape(-1).astype(np.int64)
    f = np.repeat(mesh.element_face.astype(np.int64), 3)
    own = _csr(ev, f, V)
    _, site = np.unique(mesh.ref_points, axis=0, return_inverse=True)
    site = site.reshape(-1).astype(np.int64)
    S = int(site.max()) + 1
    vsite = site[mesh.vertex_point.astype(np.int64)]
    s0, s1, sf = _csr(vsite[ev], f, S)
    point = (np.ascontiguousarray(s0[vsite]), np.ascontiguousarray(s1[vsite]), sf)
    return own, point


@dataclass(frozen=True)
class VisibilityCost:
    """Constants of :func:`visibility_cost`: seconds on the 2-core development
    machine (idle), fitted to ``benchmarks/visibility.py --calibrate`` (thesis
    room and furniture room, R = 64 and 128; see docs/visibility.md).  Only their
    ratios matter; :func:`shoot_progressive` rescales each mode's prediction
    by what its shots actually took."""

    ray_s: float = 1.0e-7
    """One BSP visibility ray among 1000 occluder triangles (furniture room,
    SAH tree with subtree boxes, both threads: 0.10 us)."""
    ray_exponent: float = 0.3
    """Ray cost grows as (triangles / 1000) ** ray_exponent: slowly, as the
    boxes keep a ray to the nodes near it (thesis room, 194 triangles: 0.2 us
    measured on a shot of 24k rays, where fixed costs weigh)."""
    lookup_s: float = 4.5e-8
    """One pre-test look-up (projection, candidate list, its triangle tests) at
    R = 128 (1.4e-8 at R = 64): half a ray, as the ray's own triangle test
    confirms every answer."""
    pixel_s: float = 5.0e-8
    """Clearing and filling one hemicube pixel, all buffers (3 R^2 per hemicube;
    furniture room: 1.2 ms at R = 64, 3.8 ms at R = 128)."""
    triangle_s: float = 5.0e-7
    """Transforming, clipping and setting up one triangle on the five faces."""
    hemicube_s: float = 5.0e-5
    """Fixed cost of one hemicube (kernel launches, reductions)."""
    ambiguous: float = 0.1
    """Fraction of pre-tested pairs left ambiguous before any has been measured."""
    margin: float = 1.25
    """``auto`` takes the hybrid only when predicted this many times cheaper:
    the benchmark's repeated timings on the shared machine spread by ~20 %."""


def visibility_cost(n_tests: int, n_subsources: int, n_triangles: int, resolution: int,
                    ambiguous: float, c: VisibilityCost = VisibilityCost()):
    """Predicted seconds ``(rays, hemicube+rays)`` of one shot's visibility.

    A shot tests ``n_tests`` (subsource, vertex) pairs (receivers in front of
    each of its ``n_subsources`` subsources).  Pure rays cost one ray per pair,
    ``ray = ray_s (n_triangles / 1000) ** ray_exponent``.  The hybrid renders
    one hemicube per subsource (a fixed part, every occluder triangle set up,
    ``3 R^2`` pixels cleared and filled), looks up every pair, and still casts
    a ray for the ambiguous fraction:

        rays    = n_tests * ray
        hybrid  = n_subsources * (hemicube_s + n_triangles * triangle_s + 3 R^2 * pixel_s)
                  + n_tests * (lookup_s + ambiguous * ray)

    The form factors of visible pairs and the pairs that descend into a
    subsource's children (near receivers) cost the same in both modes and are
    left out.  So the hybrid pays once its saved rays, ``n_tests ((1 -
    ambiguous) ray - lookup_s)``, exceed the hemicubes' set-up: on a few
    hundred vertices it does not (thesis Fig. 4.1: 796 vertices), on many
    thousands it does; and never while a ray costs less than a look-up.
    """
    ray = c.ray_s * (max(n_triangles, 1) / 1000.0) ** c.ray_exponent
    rays = n_tests * ray
    hybrid = (n_subsources * (c.hemicube_s + n_triangles * c.triangle_s + 3.0 * resolution * resolution * c.pixel_s)
              + n_tests * (c.lookup_s + ambiguous * ray))
    return rays, hybrid


class HybridShots(Shots):
    """The thesis' shots (ch. 4) on a ready mesh and BSP tree: a :class:`~radiosity_usd.solve.loop.Shots`.

    The patch (face side) with the most unshot power shoots, cut into subsources;
    Baum's analytic form factor from each subsource to each vertex, visibility by
    BSP rays (or the hemicube pre-test, ``Settings.visibility``), the penumbra
    treatment on lights' shots, repeated reflector shots from their recorded rows.
    Arguments as :func:`shoot_progressive`.
    """

    def __init__(self, mesh: ReceiverMesh, bsp: BSPTree, settings: Settings, *, occluder_face=None, unshot=None,
                 emitted=None, schedule=None, gathered=None, ray_origin="power", min_subsources=1,
                 shot_rows_bytes=None, corner_unshot=None):
        if ray_origin not in ("power", "centroid"):
            raise SolverError(f"ray_origin must be 'power' or 'centroid', got {ray_origin!r}")
        self.mesh, self.bsp, self.settings = mesh, bsp, settings
        self.ray_origin, self.min_subsources = ray_origin, min_subsources
        E = mesh.n_elements
        V = mesh.n_vertices
        self.mode = mode = settings.visibility
        if mode not in VISIBILITY_METHODS:
            raise SolverError(f"setting visibility must be one of {', '.join(VISIBILITY_METHODS)}, got {mode!r}")
        if mode != "rays":
            if occluder_face is None or len(occluder_face) != bsp.v0.shape[0]:
                raise SolverError("the hemicube pre-test needs the scene face of every occluder triangle "
                                  "(pass occluder_face=occluder_faces(scene))")
            self.occluder_face = np.ascontiguousarray(occluder_face, dtype=np.int32)
            (self.vf_start, self.vf_stop, self.vf_faces), _ = vertex_faces(mesh)
            self.R = R = int(settings.hemicube_resolution)
            # hemicubes rendered at once (one parallel region each way), within a memory budget
            C = PRETEST_CANDIDATES
            self.batch = batch = max(1, min(64, HEMICUBE_BATCH_BYTES // (5 * R * R * (16 + 12 * C))))
            self.hc_ids = np.empty((batch, 5, R, R), np.int32)
            self.hc_tri = np.empty((batch, 5, R, R), np.int32)
            self.hc_depth = np.empty((batch, 5, R, R))
            self.hc_cz = np.empty((batch, 5, R, R, C))
            self.hc_cf = np.empty((batch, 5, R, R, C), np.int32)
            self.hc_frames = np.empty((batch, 3, 3))
            self.acc = np.zeros((V, 3))
            self.pretest_counts = np.zeros((V, 3), np.int64)
            self.decided = np.zeros((V, 2), np.int64)
        if corner_unshot is not None:
            if corner_unshot.shape != (E, 3, 3):
                raise SolverError(f"corner_unshot must have shape ({E}, 3, 3), got {corner_unshot.shape}")
            if unshot is None:
                unshot = corner_unshot.mean(axis=1)
        if unshot is None:
            unshot = mesh.element_emission.copy()
        elif unshot.shape != (E, 3):
            raise SolverError(f"unshot must have shape ({E}, 3), got {unshot.shape}")
        if gathered is not None and settings.penumbra != "off":
            raise SolverError("gathering before reflectance needs penumbra='off'")
        self.unshot, self.gathered = unshot, gathered
        self.ones = np.ones((V, 3)) if gathered is not None else None
        self.received = np.zeros((V, 3))
        self.d_rad = np.zeros((V, 3))
        self.rays = np.zeros(V, np.int64)
        self.mixed = np.zeros(V, np.int8)
        self.n_penumbra = 0
        self.clips = np.zeros(V, np.int64)
        self.clip_fallbacks = np.zeros(V, np.int64)
        self.node_u = np.zeros((mesh.node_area.shape[0], 3))
        self.node_org = mesh.node_centroid.copy()  # ray origins (and near-field centres) of the nodes
        leaf = mesh.node_child_count == 0
        self.elem_cen = np.empty((E, 3))
        self.elem_cen[mesh.node_leaf_start[leaf]] = mesh.node_centroid[leaf]
        self.subs = np.empty(max(1, mesh.node_area.shape[0]), np.int32)
        self.lum = lum = LUMINANCE.copy()
        self.patch_start = patch_start = mesh.patch_leaf_start.astype(np.int64)
        # the patches that emit: their shots get the penumbra treatment
        self.lights = (np.add.reduceat(mesh.element_emission.max(axis=1), patch_start) > 0
                       if patch_start.size else np.zeros(0, bool))
        self.elem_power = mesh.element_area * (unshot @ lum)
        self.emitted = float(self.elem_power.sum()) if emitted is None else float(emitted)
        self.todo = None if schedule is None else [int(p) for p in schedule][::-1]
        # a schedule's shots send what their patches had unshot when it began: what they
        # receive from each other waits until its end
        self.pending = None if schedule is None else np.zeros_like(unshot)
        # the elements' unshot radiosity at their corners (their linear field; its mean is
        # ``unshot``): what they were given is uniform, what they receive is per vertex
        self.corner_unshot = (np.repeat(unshot[:, None, :], 3, axis=1) if corner_unshot is None
                              else corner_unshot)
        self.corner_pending = None if schedule is None else np.zeros_like(self.corner_unshot)
        self.idle = E == 0 or self.emitted <= 0.0 or not np.any(self.elem_power > 0)
        self.max_power = settings.max_subsource_power * self.emitted
        self.near2 = settings.near_distance**2
        # every node's near field (node_near_field: wider where its radiosity varies)
        self.node_near2 = np.full(max(1, mesh.node_area.shape[0]), self.near2)
        self.near_fixed = np.zeros(len(mesh.patch_roots), bool)
        # every leaf's linear field (leaf_linear_field: 0 where its corners agree)
        self.node_lin2 = np.zeros(max(1, mesh.node_area.shape[0]))
        self.total_rays = 0
        self.total_subs = 0
        self.hc_shots = 0
        self.hc_count = np.zeros(3, np.int64)  # pre-test answers so far: ambiguous, invisible, visible
        self.scale = [1.0, 1.0]  # auto: measured / predicted seconds of rays, hybrid
        self.measured = [0.0, 0.0]
        self.expected = [0.0, 0.0]
        self.n_tri = int(bsp.v0.shape[0])
        self.packed = bsp.packed()  # the BSP in the layout the shot kernels walk
        self.parts = (bsp.parts if CULL_HIDDEN and bsp.parts is not None else ConvexParts.empty()).arrays()
        self.t_vis = 0.0
        self.t_penumbra = 0.0
        if shot_rows_bytes is None:
            shot_rows_bytes = shot_rows_budget(SHOT_ROWS_BYTES)  # SHOT_ROWS_BYTES unless memory is short
        self.cache = ShotRows(shot_rows_bytes) if shot_rows_bytes > 0 else None
        self.patch_shots = np.zeros(len(patch_start), np.int64)
        self.vis_w = np.zeros((mesh.node_area.shape[0], MAX_VIS)) if self.cache is not None else None
        self._patch_power = None
        self._light_tris: dict[int, np.ndarray] = {}

    # ------------------------------------------------------------------ Shots
    def residual(self) -> float:
        if self.idle:
            return 0.0
        self._patch_power = (np.add.reduceat(self.elem_power, self.patch_start) if self.patch_start.size
                             else np.zeros(0))
        return float(self._patch_power.sum()) / self.emitted

    def next(self, remaining: int):
        if self.todo is None:
            return int(np.argmax(self._patch_power))
        mesh = self.mesh
        while self.todo:
            p = self.todo.pop()
            if np.any(self.unshot[mesh.patch_leaf_start[p]:mesh.patch_leaf_stop[p]] > 0):
                return p
        return None

    def radiosity(self) -> np.ndarray:
        return self.mesh.vertex_emission + self.received

    def shoot(self, p: int) -> int:
        mesh, settings, unshot = self.mesh, self.settings, self.unshot
        node_u, node_org, subs, lum = self.node_u, self.node_org, self.subs, self.lum
        d_rad, rays, mixed = self.d_rad, self.rays, self.mixed
        vpos = mesh.vertex_sample
        ns, ne = int(mesh.patch_node_start[p]), int(mesh.patch_node_stop[p])
        node_unshot(ns, ne, mesh.node_leaf_start, mesh.node_leaf_stop, mesh.element_area, unshot, mesh.node_area, node_u)
        if not self.near_fixed[p]:
            self._near_field(p, ns, ne)  # after node_u: it is the nodes' mean at the first shot
        if self.ray_origin == "power":
            node_ray_origins(ns, ne, mesh.node_leaf_start, mesh.node_leaf_stop, mesh.element_area, unshot,
                             self.elem_cen, lum, mesh.node_centroid, node_org)
        max_power = self.max_power
        if self.min_subsources > 1:
            max_power = min(max_power, float(self._patch_power[p]) / self.min_subsources)
        k = select_subsources(
            mesh.patch_roots[p], mesh.node_area, mesh.node_edge, node_u,
            mesh.node_child_start, mesh.node_child_count, mesh.node_children,
            lum, max_power, settings.max_subsource_edge, subs,
        )
        # a light's shot with a penumbra treatment needs its rays (``mixed``); every other
        # patch that shot before repeats its recorded rows, whatever the visibility mode
        rows = None
        t_cache = time.perf_counter()
        if self.cache is not None and not (settings.penumbra != "off" and self.lights[p]):
            rows = self.cache.lookup(p, subs[:k])
            if rows is None and self.patch_shots[p] >= RECORD_AFTER:
                rows = self.cache.record(p, mesh, subs[:k], settings, self.node_near2, self.node_lin2, self.packed,
                                         rays)
        t_cache = time.perf_counter() - t_cache
        use_hc = rows is None and self.mode == "hemicube+rays"
        n_tests = 0
        if rows is None and self.mode == "auto":
            n_tests = count_front(vpos, mesh.vertex_receiver, mesh.node_normal, node_org,
                                  subs, k, settings.ray_epsilon)
            tested = int(self.hc_count.sum())
            amb = self.hc_count[0] / tested if tested else VisibilityCost.ambiguous
            c_rays, c_hc = visibility_cost(n_tests, k, self.n_tri, settings.hemicube_resolution, amb)
            # in-run calibration: each prediction scaled by measured / predicted
            # seconds of that mode's shots so far (of the other mode's while
            # one has not run: a speed factor of this machine and scene)
            scale, expected = self.scale, self.expected
            s_rays = scale[0] if expected[0] > 0 else scale[1]
            s_hc = scale[1] if expected[1] > 0 else scale[0]
            use_hc = c_hc * s_hc * VisibilityCost.margin < c_rays * s_rays
        t0 = time.perf_counter()
        if use_hc:
            self._shoot_hemicubes(k)  # applies the reflectance and gathers itself
        else:
            # gathering (two-level coarse shots) receives before the reflectance, then applies it
            vrho = mesh.vertex_reflectance if self.ones is None else self.ones
            if rows is not None:
                vis_weights(ns, ne, mesh.node_area, node_u, mesh.node_child_start, mesh.node_child_count,
                            mesh.node_children, lum, self.vis_w)
                shoot_rows(rows[0], rows[1], rows[2], rows[4], self.vis_w, node_u, mesh.node_leaf_start,
                           self.corner_unshot, vrho, mesh.vertex_receiver, d_rad, rays, mixed)
            else:
                shoot(
                    vpos, mesh.vertex_normal, vrho, mesh.vertex_receiver,
                    mesh.node_points, mesh.node_normal, node_org, mesh.node_area,
                    mesh.node_child_start, mesh.node_child_count, mesh.node_children, node_u,
                    mesh.node_leaf_start, self.corner_unshot, subs, k, self.node_near2, self.node_lin2,
                    settings.ray_epsilon,
                    *self.packed,
                    d_rad, rays, mixed,
                )
            if self.ones is not None:
                self.gathered += d_rad
                d_rad *= mesh.vertex_reflectance
        l0, l1 = int(mesh.patch_leaf_start[p]), int(mesh.patch_leaf_stop[p])
        dt = time.perf_counter() - t0  # the visibility mode's part of the shot (what auto compares)
        t_pen0 = time.perf_counter()
        if settings.penumbra != "off" and self.lights[p]:
            self._penumbrae(p, k, l0, l1)
        self.t_penumbra += time.perf_counter() - t_pen0
        self.t_vis += time.perf_counter() - t0 + t_cache
        if self.mode == "auto" and n_tests > 0:
            # the predicted time of the mode just run (before scaling)
            i = 1 if use_hc else 0
            self.measured[i] += dt
            self.expected[i] += c_hc if use_hc else c_rays
            self.scale[i] = self.measured[i] / self.expected[i] if self.expected[i] > 0 else 1.0
        unshot[l0:l1] = 0.0
        self.corner_unshot[l0:l1] = 0.0
        self.patch_shots[p] += 1
        pending = self.pending
        if pending is None:
            gather_to_corners(mesh.element_vertices, d_rad, unshot, self.corner_unshot)
        else:
            gather_to_corners(mesh.element_vertices, d_rad, pending, self.corner_pending)
        self.received += d_rad
        self.elem_power = mesh.element_area * ((unshot if pending is None else unshot + pending) @ lum)
        self.total_rays += int(rays.sum())
        self.total_subs += k
        return 1

    def _near_field(self, p: int, ns: int, ne: int) -> None:
        """Patch ``p``'s nodes' near fields (:func:`node_near_field`), fixed at its first shot
        from the variation of its radiosity then: what it had unshot at the start (its
        emission, or a two-level bake's reflected direct light) and all it received since,
        which until that first shot is its unshot radiosity (in a schedule, with what waits
        in ``pending``); ``node_u`` holds its nodes' means of it.

        Fixed, so that every shot of a patch reaches the vertices through the same
        weights: the bake then converges to the fixed point of one linear system (a
        closed room of uniform emission and reflectance stays uniform to the
        tolerance, tests/test_methods.py).  Widened from shot to shot, they made the
        furnace box's corners 0.7 % off (max edge 1/8 of its side); fixed, 0.08 %
        (6e-6 with the thesis' near field alone; 0.09 % against 0.39 % at 1/4 of the
        side); and they would record the patch's rows again and again."""
        mesh = self.mesh
        elem, node, corner = self.unshot, self.node_u, self.corner_unshot
        if self.pending is not None:
            elem = self.unshot + self.pending
            corner = self.corner_unshot + self.corner_pending
            node = np.empty_like(self.node_u)
            node_unshot(ns, ne, mesh.node_leaf_start, mesh.node_leaf_stop, mesh.element_area, elem, mesh.node_area,
                        node)
        node_near_field(ns, ne, mesh.node_leaf_start, mesh.node_leaf_stop, elem, node, self.lum,
                        self.near2, NEAR_FIELD_ERROR, NEAR_FIELD_CONTACT, NEAR_FIELD_MAX, self.node_near2)
        leaf_linear_field(ns, ne, mesh.node_child_count, mesh.node_leaf_start, node, corner, self.lum,
                          NEAR_FIELD_ERROR, NEAR_FIELD_CONTACT, NEAR_FIELD_MAX, self.node_lin2)
        self.near_fixed[p] = True

    def _shoot_hemicubes(self, k: int) -> None:
        """The §4.1 item-buffer pre-test at every subsource, a ray only where it is ambiguous."""
        mesh, settings, bsp = self.mesh, self.settings, self.bsp
        acc, rays, decided, batch = self.acc, self.rays, self.decided, self.batch
        acc[:] = 0.0
        rays[:] = 0
        decided[:] = 0
        for s0 in range(0, k, batch):
            s1 = min(k, s0 + batch)
            sel = self.subs[s0:s1]
            cen = np.ascontiguousarray(self.node_org[sel])
            nrm = np.ascontiguousarray(mesh.node_normal[sel])
            m = s1 - s0
            # near plane below eps / sqrt(3): every hit a ray counts is rendered
            render_item_buffers(cen, nrm, self.R, 0.5 * settings.ray_epsilon, bsp.v0, bsp.e1, bsp.e2,
                                self.occluder_face, self.hc_ids[:m], self.hc_tri[:m], self.hc_depth[:m],
                                self.hc_cz[:m], self.hc_cf[:m])
            for h in range(m):
                self.hc_frames[h] = hemicube_frame(*nrm[h])
            shoot_hemicubes(
                mesh.vertex_sample, mesh.vertex_normal, mesh.vertex_receiver,
                mesh.node_points, mesh.node_normal, self.node_org, mesh.node_area,
                mesh.node_child_start, mesh.node_child_count, mesh.node_children, self.node_u,
                mesh.node_leaf_start, self.corner_unshot, self.subs, s0, s1, self.node_near2, self.node_lin2,
                settings.ray_epsilon,
                *self.packed,
                self.hc_ids, self.hc_tri, self.hc_cz, self.hc_cf, self.hc_frames, self.R,
                self.vf_start, self.vf_stop, self.vf_faces,
                settings.hemicube_visible_radius, HEMICUBE_INVISIBLE_RADIUS, acc, rays, self.pretest_counts,
                decided,
            )
        np.multiply(mesh.vertex_reflectance, acc, out=self.d_rad)
        if self.gathered is not None:
            self.gathered += acc
        np.logical_and(decided[:, 0] > 0, decided[:, 1] > 0, out=self.mixed, casting="unsafe")
        self.hc_count = self.pretest_counts.sum(axis=0)
        self.hc_shots += 1

    def _penumbrae(self, p: int, k: int, l0: int, l1: int) -> None:
        """A light's shot (docs/speed_accuracy.md: the reflectors' shots, many and dim, keep one
        ray per subsource): the vertices in a partial shadow get the exact (clipped) or sampled
        visible part of every subsource.  Those vertices are the ones whose subsources' centre
        rays disagree and, found exactly, the others from which some occluder hides part of the
        light (:func:`flag_hidden_sources`: the occluders' shadow volumes, thesis ch. 5)."""
        mesh, settings = self.mesh, self.settings
        flag_hidden_sources(mesh.vertex_sample, mesh.vertex_normal, mesh.vertex_receiver, self._light_triangles(p),
                            settings.ray_epsilon, *self.packed, self.mixed, HIDDEN_MARK)
        args = (mesh.vertex_sample, mesh.vertex_normal, mesh.vertex_reflectance, mesh.vertex_receiver,
                mesh.node_points, mesh.node_normal, self.node_org, mesh.node_area,
                mesh.node_child_start, mesh.node_child_count, mesh.node_children, self.node_u)
        if settings.penumbra == "exact":
            # the clip is exact whatever the piece: a light that sends the same
            # everywhere is clipped whole (its roots), not by its subsources
            u = self.unshot[l0:l1]
            if CLIP_WHOLE_LIGHTS and np.all(np.abs(u - u[0]) <= 1e-12 * np.abs(u[0])):
                clip_subs = np.ascontiguousarray(mesh.patch_roots[p], dtype=np.int32)
            else:
                clip_subs = self.subs[:k]
            clip_penumbrae(
                *args, clip_subs, len(clip_subs), self.node_near2, settings.ray_epsilon,
                float(settings.penumbra_tolerance), *self.packed, *self.parts, self.lum, self.received,
                self.mixed, self.d_rad, self.rays, self.clips, self.clip_fallbacks,
            )
        else:
            refine_penumbrae(
                *args, self.subs, k, self.node_near2, settings.ray_epsilon, float(settings.penumbra_tolerance),
                PENUMBRA_MAX_DEPTH, PENUMBRA_BISECT, PENUMBRA_REACH,
                *self.packed, self.lum, self.received,
                self.mixed, self.d_rad, self.rays,
            )
        self.n_penumbra += int(np.count_nonzero(self.mixed))

    def _light_triangles(self, p: int) -> np.ndarray:
        """(r, 3, 3) the root triangles of light patch ``p`` (its own input triangles)."""
        got = self._light_tris.get(p)
        if got is None:
            got = np.ascontiguousarray(self.mesh.node_points[np.asarray(self.mesh.patch_roots[p], np.int64)])
            self._light_tris[p] = got
        return got

    # ------------------------------------------------------------------ results
    def finish(self, loop: dict) -> tuple[np.ndarray, dict]:
        """``(radiosity, stats)`` after :func:`progressive` returned ``loop``."""
        if self.pending is not None:
            self.unshot += self.pending
            self.corner_unshot += self.corner_pending
        stats = dict(shots=0, rays=0, subsources=0, emitted_power_w=self.emitted, residual=0.0, converged=True,
                     visibility=self.mode)
        if self.idle:
            stats["residual"] = float(self.elem_power.sum()) / self.emitted if self.emitted > 0 else 0.0
            return self.mesh.vertex_emission.copy(), stats
        check_radiosity(self.received)
        cache = self.cache
        recorded_rays = cache.rays if cache is not None else 0
        stats.update(shots=loop["shots"], rays=self.total_rays + recorded_rays, subsources=self.total_subs,
                     residual=loop["residual"], converged=loop["converged"],
                     time_receive_s=self.t_vis, time_penumbra_s=self.t_penumbra,
                     penumbra_vertex_shots=self.n_penumbra,
                     penumbra_clips=int(self.clips.sum()), penumbra_clip_fallbacks=int(self.clip_fallbacks.sum()),
                     rays_recorded=recorded_rays, repeated_shots=cache.repeated if cache is not None else 0,
                     recorded_shots=cache.recorded if cache is not None else 0,
                     shot_rows_peak_bytes=cache.peak if cache is not None else 0)
        if self.mode != "rays":
            stats.update(hemicube_shots=self.hc_shots, pretest_visible=int(self.hc_count[2]),
                         pretest_invisible=int(self.hc_count[1]), pretest_ambiguous=int(self.hc_count[0]),
                         hemicube_resolution=int(self.settings.hemicube_resolution))
        return self.mesh.vertex_emission + self.received, stats


def shoot_progressive(mesh: ReceiverMesh, bsp: BSPTree, settings: Settings, *, progress=None,
                      occluder_face=None, observer=None, unshot=None, emitted=None, schedule=None,
                      gathered=None, first_shot=0, ray_origin="power", min_subsources=1,
                      shot_rows_bytes=None, corner_unshot=None):
    """The hybrid's shots through :func:`~radiosity_usd.solve.loop.progressive` on a ready
    mesh and BSP tree; returns (radiosity, stats).

    ``occluder_face (T,) int32``: scene face of each BSP triangle, needed by the
    hemicube modes (:func:`radiosity_usd.accel.occluder_faces`).

    For the two-level solve (radiosity_usd/solve/twolevel.py):

    * ``unshot (E, 3)``: the elements' unshot radiosity to start from (default
      their emission), updated in place;
    * ``corner_unshot (E, 3, 3)``: the same at each element's corners (in
      ``element_vertices`` order), its linear field, updated in place (default: each
      corner at ``unshot``; given alone, ``unshot`` is its corners' mean);
    * ``emitted``: the power (luminance W) the residual is a share of (default
      the start's unshot power);
    * ``schedule``: shoot these patches once each, in this order, then stop
      (default: the patch with the most unshot power, until the tolerance); each
      sends what it had unshot when the call began, and what they receive is
      added to ``unshot`` at the end;
    * ``gathered (V, 3)``: adds what every vertex received before its reflectance
      (``d_rad = rho * gathered``); the penumbra treatment must be off with it;
    * ``first_shot``: the number of the shots before this call, for ``progress``;
    * ``min_subsources``: cut every shot's patch into at least this many subsources
      (by power: none carries more than its share).

    ``shot_rows_bytes``: memory for the recorded shots of patches that shoot
    again (:class:`ShotRows`; default :func:`radiosity_usd.memory.shot_rows_budget`,
    ``SHOT_ROWS_BYTES`` unless memory is short); 0 casts every shot's rays anew.

    ``ray_origin``: where a subsource's visibility ray starts, ``"power"`` (default)
    the centroid of its unshot power (:func:`node_ray_origins`), ``"centroid"`` its
    area centroid (for comparisons).
    """
    shots = HybridShots(mesh, bsp, settings, occluder_face=occluder_face, unshot=unshot, emitted=emitted,
                        schedule=schedule, gathered=gathered, ray_origin=ray_origin,
                        min_subsources=min_subsources, shot_rows_bytes=shot_rows_bytes,
                        corner_unshot=corner_unshot)
    loop = progressive(shots, settings.tolerance, settings.max_shots, progress=progress, observer=observer,
                       first_shot=first_shot)
    return shots.finish(loop)


def stage_stats(mesh: ReceiverMesh, bsp: BSPTree, t0: float, t_mesh: float, t_bsp: float, t_end: float) -> dict:
    """The statistics of a bake's stages: times (meshing, BSP, shooting), sizes."""
    return dict(
        time_mesh_s=t_mesh - t0,
        time_bsp_s=t_bsp - t_mesh,
        time_shoot_s=t_end - t_bsp,
        vertices=mesh.n_vertices,
        elements=mesh.n_elements,
        bsp_nodes=int(bsp.n_nodes),
        bsp_references=int(bsp.n_references),
        occluder_triangles=int(bsp.v0.shape[0]),
    )


def solve_uniform(scene, settings: Settings, *, progress=None, observer=None) -> Solution:
    """The hybrid on a uniform mesh (``settings`` resolved)."""
    t0 = time.perf_counter()
    mesh = uniform_mesh(scene, settings)
    t_mesh = time.perf_counter()
    bsp = build_occluders(scene, settings.bsp_seed)
    t_bsp = time.perf_counter()
    radiosity, stats = shoot_progressive(mesh, bsp, settings, progress=progress, observer=observer,
                                         occluder_face=occluder_faces(scene))
    stats.update(stage_stats(mesh, bsp, t0, t_mesh, t_bsp, time.perf_counter()))
    return Solution(mesh=mesh, radiosity=radiosity, settings=settings, stats=stats)
