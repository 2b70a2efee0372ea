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

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from .accel import BSPTree, ConvexParts, build_bsp
from .budget import shot_rows_budget
from .errors import SolverError
from .kernels.hemicube import PRETEST_CANDIDATES, hemicube_frame, render_item_buffers
from .kernels.shoot import (MAX_VIS, PENUMBRA_BISECT, PENUMBRA_MAX_DEPTH, PENUMBRA_REACH, PENUMBRA_RINGS, clip_penumbrae,
                            count_front, flag_neighbours, gather_blocks, gather_to_elements, node_ray_origins, node_unshot,
                            record_blocks, record_rows, refine_penumbrae, row_lengths, select_subsources, shoot,
                            shoot_hemicubes, shoot_rows, vis_weights)
from .meshing import LUMINANCE, ReceiverMesh, build_receiver_mesh
from .scene import FACE_KIND_LIGHT, Scene
from .surface_values import apply_textures


#: values of ``Settings.visibility``
VISIBILITY_METHODS = ("rays", "hemicube+rays", "auto")

#: values of ``Settings.subdivision``
SUBDIVISION_METHODS = ("uniform", "adaptive")

#: values of ``Settings.penumbra``
PENUMBRA_METHODS = ("exact", "sampled", "off")

#: values of ``Settings.method``: the whole-solver form-factor methods (radiosity_usd/methods.py)
SOLVER_METHODS = ("hybrid", "hemicube", "wallace")

#: memory for the hemicubes of one batch (bytes)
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

#: the pre-test never calls a vertex invisible while its own polygon is in a
#: pixel within this radius of its own (thesis §4.1: the 8 neighbours)
HEMICUBE_INVISIBLE_RADIUS = 1


@dataclass
class Settings:
    """Solver settings.  Lengths in metres; ``None`` means "derive from the scene"."""

    max_edge: float | None = None
    """Longest element edge (m); default: scene diagonal / 32."""
    tolerance: float = 1e-3
    """Stop when the unshot power is below this fraction of the emitted power."""
    max_shots: int = 100_000
    max_subsource_power: float = 0.05
    """Largest share of the total emitted power one subsource may carry (thesis §3.4 iii)."""
    max_subsource_edge: float | None = None
    """Longest subsource edge (m); default: 4 x max_edge.  The shots of a two-level
    bake's coarse mesh scale it by indirect_max_edge / max_edge."""
    indirect_max_edge: float | None = None
    """Two-level bake (radiosity_usd/twolevel.py, uniform hybrid only): light that has
    bounced at least once is received on a mesh of this max edge (m) and interpolated
    to the output vertices, when it is at least TWO_LEVEL_RATIO x max_edge; smaller
    values receive everything on the output mesh.  Default: scene diagonal / 32
    (the default max_edge), so a default bake is one-level."""
    near_distance: float = 1.0
    """Normalised distance (distance / sqrt(area)) below which a subsource is split
    further for that receiver (thesis §3.4 ii uses 0.3 for the hemicube)."""
    penumbra: str = "exact"
    """What a vertex in the penumbra of a light's shot gets (``PENUMBRA_METHODS``).
    A vertex is in a penumbra when some of the shot's subsources are visible
    from it and some blocked (one ray each); it and two rings of its mesh
    neighbours are then redone: ``"exact"`` (default) each subsource's visible part found by
    clipping the occluders between it and the vertex
    (radiosity_usd/kernels/shadow_clip.py), Baum's formula on it; ``"sampled"``
    each subsource on the shadow's edge tested at points and cut into pieces;
    ``"off"`` one ray per subsource, whole or nothing.  The shots of patches that
    do not emit (reflectors: many, dim, with soft shadows) always take one ray
    per subsource.  docs/speed_accuracy.md has the error and the cost of each."""
    penumbra_tolerance: float = 0.005
    """The error a penumbra vertex may keep per shot, as a share of what it
    receives.  ``"exact"``: the subsources that would bring least, together at
    most this share, keep one ray; ``"sampled"``: a piece on a shadow's edge is
    cut into four while its form factor is above this share (thesis §3.4:
    subsources small where a shadow edge crosses them)."""
    crease_angle: float = 20.0
    """Degrees; vertices are split where faces meet at a larger angle."""
    ray_epsilon: float | None = None
    """Ray end-point margin (m); default: 1e-8 x scene diagonal."""
    bsp_seed: int = 0
    area_threshold: float | None = None
    """Smallest element area (m^2) the mesher may make (thesis §6.4); per-prim
    ``radiosity:minElementArea`` takes precedence; None: no bound."""
    form_factor_threshold: float | None = None
    """Thesis §6.4, adaptive subdivision only: a receiving element whose form
    factor from the shooting patch (unoccluded, the patch's area weighed by
    reciprocity) exceeds this is split until it no longer does or
    ``area_threshold`` stops it, in (0, 1]; None: no form-factor refinement."""
    visibility: str = "rays"
    """How a subsource/vertex pair's visibility is decided (thesis ch. 4):
    ``"rays"`` one BSP ray per pair; ``"hemicube+rays"`` the §4.1 item-buffer
    pre-test at each subsource, a ray only where it is ambiguous; ``"auto"``
    per shot, whichever :func:`visibility_cost` predicts cheaper.  All three
    classify the same pairs as visible on the test scenes (tests/test_hemicube.py)."""
    hemicube_resolution: int = 128
    """Pixels along a hemicube face's edge (even, >= 8)."""
    hemicube_visible_radius: int = -1
    """Pre-test rule for "visible": -1 (default) the exact test (every triangle
    that meets the vertex's pixel nearer than the vertex misses the segment;
    docs/visibility.md); r >= 0 the item-buffer rule, the vertex's polygon in
    every pixel within Chebyshev radius r (0: the thesis' single pixel; 1:
    with its 8 neighbours), which is resolution-dependent (see issue 3)."""
    subdivision: str = "uniform"
    """Receiver meshing (``SUBDIVISION_METHODS``): ``"uniform"`` every element edge
    <= max_edge, meshed once; ``"adaptive"`` max_edge is the coarse start, refined
    at every shot along shadow boundaries and radiosity gradients (radiosity_usd/subdivide.py)."""
    method: str = "hybrid"
    """Whole-solver method (``SOLVER_METHODS``): ``"hybrid"`` this module (thesis ch. 4);
    ``"hemicube"`` Cohen & Greenberg element radiosity; ``"wallace"`` ray-traced disks
    (radiosity_usd/methods.py)."""

    def resolved(self, scene: Scene) -> "Settings":
        s = Settings(**asdict(self))
        diag = scene.scene_diagonal() or 1.0
        if s.max_edge is None:
            s.max_edge = diag / 32.0
        if s.max_subsource_edge is None:
            s.max_subsource_edge = 4.0 * s.max_edge
        if s.indirect_max_edge is None:
            s.indirect_max_edge = diag / 32.0
        if s.ray_epsilon is None:
            s.ray_epsilon = 1e-8 * diag
        for name in ("max_edge", "max_subsource_edge", "indirect_max_edge", "ray_epsilon"):
            v = getattr(s, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise SolverError(f"setting {name} must be a positive length in metres, got {v!r}")
        if s.area_threshold is not None and not (math.isfinite(s.area_threshold) and s.area_threshold > 0):
            raise SolverError(f"setting area_threshold must be a positive area in m^2, got {s.area_threshold!r}")
        if s.form_factor_threshold is not None and not (math.isfinite(s.form_factor_threshold)
                                                        and 0 < s.form_factor_threshold <= 1):
            raise SolverError(f"setting form_factor_threshold must lie in (0, 1], got {s.form_factor_threshold!r}")
        if not (0 < s.tolerance < 1):
            raise SolverError(f"setting tolerance must lie in (0, 1), got {s.tolerance!r}")
        if not (math.isfinite(s.penumbra_tolerance) and 0 < s.penumbra_tolerance < 1):
            raise SolverError(f"setting penumbra_tolerance must lie in (0, 1), got {s.penumbra_tolerance!r}")
        if s.penumbra not in PENUMBRA_METHODS:
            raise SolverError(f"setting penumbra must be one of {', '.join(PENUMBRA_METHODS)}, got {s.penumbra!r}")
        if s.subdivision not in SUBDIVISION_METHODS:
            raise SolverError(f"setting subdivision must be one of {', '.join(SUBDIVISION_METHODS)}, got {s.subdivision!r}")
        if s.method not in SOLVER_METHODS:
            raise SolverError(f"setting method must be one of {', '.join(SOLVER_METHODS)}, got {s.method!r}")
        if s.visibility not in VISIBILITY_METHODS:
            raise SolverError(f"setting visibility must be one of {', '.join(VISIBILITY_METHODS)}, got {s.visibility!r}")
        r = s.hemicube_resolution
        if not (isinstance(r, int) and r >= 8 and r % 2 == 0 and r <= 8192):
            raise SolverError(f"setting hemicube_resolution must be an even integer in [8, 8192], got {r!r}")
        if not (isinstance(s.hemicube_visible_radius, int) and -1 <= s.hemicube_visible_radius <= 4):
            raise SolverError(f"setting hemicube_visible_radius must be an integer in [-1, 4], got {s.hemicube_visible_radius!r}")
        if s.max_shots < 0:
            raise SolverError(f"setting max_shots must be >= 0, got {s.max_shots!r}")
        return s


@dataclass
class Solution:
    mesh: ReceiverMesh
    radiosity: np.ndarray  # (V, 3) W m^-2, B = E + R at every vertex
    settings: Settings
    stats: dict = field(default_factory=dict)

    @property
    def radiance(self) -> np.ndarray:
        """Outgoing radiance L = B / pi (W sr^-1 m^-2) at every vertex."""
        return self.radiosity / math.pi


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
    those whose power cut a node further (``max_subsource_power``).
    At most ``budget`` bytes are kept (and while recording, at most twice that);
    patches that do not fit shoot as before.  The memory estimate (budget.py) counts
    them (``ROW_BYTES_PER_RECEIVER``), and the budget shrinks when memory is short
    (``budget.shot_rows_budget``).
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

    def record(self, p: int, mesh: ReceiverMesh, subs: np.ndarray, settings: Settings, near2: float, packed,
               rays: np.ndarray):
        """Record patch ``p``'s cut by edge and shape (:func:`record_rows`, the rays
        cast into ``rays``) and return its rows; None, and nothing cast, when that cut
        does not hold ``subs`` or its rows do not fit."""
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
                mesh.node_children, geo, kg, near2, settings.ray_epsilon)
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


def _occluding(scene: Scene) -> np.ndarray:
    """(T,) bool: the triangles that occlude.  Lights do not; and in a scene that emits
    nothing no ray is ever cast, so none do (a 708k-triangle corpus scene without
    emitters spent 474 of its 487 s building a tree it never used)."""
    if not np.any(scene.face_emission > 0):
        return np.zeros(scene.triangles.shape[0], bool)
    return scene.face_kind[scene.triangle_face] != FACE_KIND_LIGHT


def build_occluders(scene: Scene, seed: int = 0, split_cost: str = "sah") -> BSPTree:
    """BSP tree of every surface and occluder-only triangle (lights do not occlude)."""
    surf = _occluding(scene)
    return build_bsp(scene.points, np.ascontiguousarray(scene.triangles[surf]), seed=seed, split_cost=split_cost)


def occluder_faces(scene: Scene) -> np.ndarray:
    """(T,) int32 scene face of every occluder triangle (rows of :func:`build_occluders`)."""
    return np.ascontiguousarray(scene.triangle_face[_occluding(scene)], dtype=np.int32)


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


#: a two-level bake needs a coarse mesh at least this many times coarser (in edge length)
TWO_LEVEL_RATIO = 2.0


def two_level(settings: Settings) -> bool:
    """Whether ``solve`` bakes these resolved settings in two levels."""
    return (settings.method == "hybrid" and settings.subdivision == "uniform"
            and settings.indirect_max_edge >= TWO_LEVEL_RATIO * settings.max_edge)


def solve(scene: Scene, settings: Settings | None = None, *, progress=None, observer=None) -> Solution:
    """Mesh the scene and shoot until the unshot power is below the tolerance.

    ``progress(shot, residual)`` is called after every shot when given;
    ``observer(shot, residual, mesh, radiosity)`` too, with the current (V, 3)
    vertex radiosity (a fresh array), e.g. to write snapshots.
    """
    settings = (settings or Settings()).resolved(scene)
    if settings.method != "hybrid":
        from .methods import SOLVERS

        return SOLVERS[settings.method](scene, settings, progress=progress, observer=observer)
    if settings.subdivision == "adaptive":
        from .subdivide import solve_adaptive

        return solve_adaptive(scene, settings, progress=progress, observer=observer)
    if two_level(settings):
        from .twolevel import solve_two_level

        return solve_two_level(scene, settings, progress=progress, observer=observer)
    t0 = time.perf_counter()
    mesh = build_receiver_mesh(
        scene,
        settings.max_edge,
        crease_angle_deg=settings.crease_angle,
        max_subsource_power=settings.max_subsource_power,
        min_area=settings.area_threshold,
    )
    apply_textures(scene, mesh)
    t_mesh = time.perf_counter()
    bsp = build_occluders(scene, settings.bsp_seed)
    t_bsp = time.perf_counter()
    radiosity, stats = shoot_progressive(mesh, bsp, settings, progress=progress, observer=observer,
                                         occluder_face=occluder_faces(scene))
    stats.update(stage_stats(mesh, bsp, t0, t_mesh, t_bsp, time.perf_counter()))
    return Solution(mesh=mesh, radiosity=radiosity, settings=settings, stats=stats)


def stage_stats(mesh: ReceiverMesh, bsp: BSPTree, t0: float, t_mesh: float, t_bsp: float, t_end: float) -> dict:
    """The statistics of a uniform bake's stages: times (meshing, BSP, shooting), sizes."""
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


def shoot_progressive(mesh: ReceiverMesh, bsp: BSPTree, settings: Settings, *, progress=None,
                      occluder_face=None, observer=None, unshot=None, emitted=None, schedule=None,
                      gathered=None, first_shot=0, ray_origin="power", min_subsources=1,
                      shot_rows_bytes=None):
    """The shooting loop on a ready mesh and BSP tree; returns (radiosity, stats).

    ``occluder_face (T,) int32``: scene face of each BSP triangle, needed by the
    hemicube modes (:func:`occluder_faces`).

    For the two-level solve (radiosity_usd/twolevel.py):

    * ``unshot (E, 3)``: the elements' unshot radiosity to start from (default
      their emission), updated in place;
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
    again (:class:`ShotRows`; default :func:`radiosity_usd.budget.shot_rows_budget`,
    ``SHOT_ROWS_BYTES`` unless memory is short); 0 casts every shot's rays anew.

    ``ray_origin``: where a subsource's visibility ray starts, ``"power"`` (default)
    the centroid of its unshot power (:func:`node_ray_origins`), ``"centroid"`` its
    area centroid (the code before; for comparisons).
    """
    if ray_origin not in ("power", "centroid"):
        raise SolverError(f"ray_origin must be 'power' or 'centroid', got {ray_origin!r}")
    E = mesh.n_elements
    V = mesh.n_vertices
    mode = settings.visibility
    if mode not in VISIBILITY_METHODS:
        raise SolverError(f"setting visibility must be one of {', '.join(VISIBILITY_METHODS)}, got {mode!r}")
    if mode != "rays":
        if occluder_face is None or len(occluder_face) != bsp.v0.shape[0]:
            raise SolverError("the hemicube pre-test needs the scene face of every occluder triangle "
                              "(pass occluder_face=occluder_faces(scene))")
        occluder_face = np.ascontiguousarray(occluder_face, dtype=np.int32)
        (vf_start, vf_stop, vf_faces), _ = vertex_faces(mesh)
        R = int(settings.hemicube_resolution)
        # hemicubes rendered at once (one parallel region each way), within a memory budget
        C = PRETEST_CANDIDATES
        batch = max(1, min(64, HEMICUBE_BATCH_BYTES // (5 * R * R * (16 + 12 * C))))
        hc_ids = np.empty((batch, 5, R, R), np.int32)
        hc_tri = np.empty((batch, 5, R, R), np.int32)
        hc_depth = np.empty((batch, 5, R, R))
        hc_cz = np.empty((batch, 5, R, R, C))
        hc_cf = np.empty((batch, 5, R, R, C), np.int32)
        hc_frames = np.empty((batch, 3, 3))
        acc = np.zeros((V, 3))
        pretest_counts = np.zeros((V, 3), np.int64)
        decided = np.zeros((V, 2), np.int64)
    if unshot is None:
        unshot = mesh.element_emission.copy()
    elif unshot.shape != (E, 3):
        raise SolverError(f"unshot must have shape ({E}, 3), got {unshot.shape}")
    if gathered is not None and settings.penumbra != "off":
        raise SolverError("gathering before reflectance needs penumbra='off'")
    ones = np.ones((V, 3)) if gathered is not None else None
    received = np.zeros((V, 3))
    d_rad = np.zeros((V, 3))
    rays = np.zeros(V, np.int64)
    mixed = np.zeros(V, np.int8)
    n_penumbra = 0
    clips = np.zeros(V, np.int64)
    clip_fallbacks = np.zeros(V, np.int64)
    node_u = np.zeros((mesh.node_area.shape[0], 3))
    node_org = mesh.node_centroid.copy()  # ray origins (and near-field centres) of the nodes
    leaf = mesh.node_child_count == 0
    elem_cen = np.empty((E, 3))
    elem_cen[mesh.node_leaf_start[leaf]] = mesh.node_centroid[leaf]
    subs = np.empty(max(1, mesh.node_area.shape[0]), np.int32)
    lum = LUMINANCE.copy()
    patch_start = mesh.patch_leaf_start.astype(np.int64)
    # the patches that emit: their shots get the penumbra treatment
    lights = (np.add.reduceat(mesh.element_emission.max(axis=1), patch_start) > 0
              if patch_start.size else np.zeros(0, bool))
    elem_power = mesh.element_area * (unshot @ lum)
    emitted = float(elem_power.sum()) if emitted is None else float(emitted)
    todo = None if schedule is None else [int(p) for p in schedule][::-1]
    # a schedule's shots send what their patches had unshot when it began: what they
    # receive from each other waits until its end
    pending = None if schedule is None else np.zeros_like(unshot)
    stats = dict(shots=0, rays=0, subsources=0, emitted_power_w=emitted, residual=0.0, converged=True,
                 visibility=mode)
    if E == 0 or emitted <= 0.0 or not np.any(elem_power > 0):
        stats["residual"] = float(elem_power.sum()) / emitted if emitted > 0 else 0.0
        return mesh.vertex_emission.copy(), stats
    max_power = settings.max_subsource_power * emitted
    near2 = settings.near_distance**2
    vpos = mesh.vertex_sample
    shots = 0
    total_rays = 0
    total_subs = 0
    hc_shots = 0
    hc_count = np.zeros(3, np.int64)  # pre-test answers so far: ambiguous, invisible, visible
    scale = [1.0, 1.0]  # auto: measured / predicted seconds of rays, hybrid
    measured = [0.0, 0.0]
    expected = [0.0, 0.0]
    n_tests = 0
    n_tri = int(bsp.v0.shape[0])
    packed = bsp.packed()  # the BSP in the layout the shot kernels walk
    parts = (bsp.parts if CULL_HIDDEN and bsp.parts is not None else ConvexParts.empty()).arrays()
    residual = 1.0
    t_vis = 0.0
    t_penumbra = 0.0
    if shot_rows_bytes is None:
        shot_rows_bytes = shot_rows_budget()  # SHOT_ROWS_BYTES unless memory is short
    cache = ShotRows(shot_rows_bytes) if shot_rows_bytes > 0 else None
    patch_shots = np.zeros(len(patch_start), np.int64)
    vis_w = np.zeros((mesh.node_area.shape[0], MAX_VIS)) if cache is not None else None
    while True:
        patch_power = np.add.reduceat(elem_power, patch_start) if patch_start.size else np.zeros(0)
        residual = float(patch_power.sum()) / emitted
        if residual < settings.tolerance:
            break
        if shots >= settings.max_shots:
            stats["converged"] = False
            break
        if todo is None:
            p = int(np.argmax(patch_power))
        elif not todo:
            break
        else:
            p = todo.pop()
            if not np.any(unshot[mesh.patch_leaf_start[p]:mesh.patch_leaf_stop[p]] > 0):
                continue
        ns, ne = int(mesh.patch_node_start[p]), int(mesh.patch_node_stop[p])
        node_unshot(ns, ne, mesh.node_leaf_start, mesh.node_leaf_stop, mesh.element_area, unshot, mesh.node_area, node_u)
        if ray_origin == "power":
            node_ray_origins(ns, ne, mesh.node_leaf_start, mesh.node_leaf_stop, mesh.element_area, unshot, elem_cen,
                             lum, mesh.node_centroid, node_org)
        k = select_subsources(
            mesh.patch_roots[p], mesh.node_area, mesh.node_edge, node_u,
            mesh.node_child_start, mesh.node_child_count, mesh.node_children,
            lum, max_power if min_subsources <= 1 else min(max_power, float(patch_power[p]) / min_subsources),
            settings.max_subsource_edge, subs,
        )
        use_hc = mode == "hemicube+rays"
        if mode == "auto":
            n_tests = count_front(vpos, mesh.vertex_receiver, mesh.node_normal, node_org,
                                  subs, k, settings.ray_epsilon)
            tested = int(hc_count.sum())
            amb = hc_count[0] / tested if tested else VisibilityCost.ambiguous
            c_rays, c_hc = visibility_cost(n_tests, k, n_tri, settings.hemicube_resolution, amb)
            # in-run calibration: each prediction scaled by measured / predicted
            # seconds of that mode's shots so far (of the other mode's while
            # one has not run: a speed factor of this machine and scene)
            s_rays = scale[0] if expected[0] > 0 else scale[1]
            s_hc = scale[1] if expected[1] > 0 else scale[0]
            use_hc = c_hc * s_hc * VisibilityCost.margin < c_rays * s_rays
        t0 = time.perf_counter()
        if use_hc:
            acc[:] = 0.0
            rays[:] = 0
            decided[:] = 0
            for s0 in range(0, k, batch):
                s1 = min(k, s0 + batch)
                sel = subs[s0:s1]
                cen = np.ascontiguousarray(node_org[sel])
                nrm = np.ascontiguousarray(mesh.node_normal[sel])
                m = s1 - s0
                # near plane below eps / sqrt(3): every hit a ray counts is rendered
                render_item_buffers(cen, nrm, R, 0.5 * settings.ray_epsilon, bsp.v0, bsp.e1, bsp.e2, occluder_face,
                                    hc_ids[:m], hc_tri[:m], hc_depth[:m], hc_cz[:m], hc_cf[:m])
                for h in range(m):
                    hc_frames[h] = hemicube_frame(*nrm[h])
                shoot_hemicubes(
                    vpos, mesh.vertex_normal, mesh.vertex_receiver,
                    mesh.node_points, mesh.node_normal, node_org, mesh.node_area,
                    mesh.node_child_start, mesh.node_child_count, mesh.node_children, node_u,
                    subs, s0, s1, near2, settings.ray_epsilon,
                    *packed,
                    hc_ids, hc_tri, hc_cz, hc_cf, hc_frames, R, vf_start, vf_stop, vf_faces,
                    settings.hemicube_visible_radius, HEMICUBE_INVISIBLE_RADIUS, acc, rays, pretest_counts,
                    decided,
                )
            np.multiply(mesh.vertex_reflectance, acc, out=d_rad)
            if gathered is not None:
                gathered += acc
            np.logical_and(decided[:, 0] > 0, decided[:, 1] > 0, out=mixed, casting="unsafe")
            hc_count = pretest_counts.sum(axis=0)
            hc_shots += 1
        else:
            vrho = mesh.vertex_reflectance if ones is None else ones
            # a light's shot with a penumbra treatment needs its rays (``mixed``)
            rows = None
            if cache is not None and not (settings.penumbra != "off" and lights[p]):
                rows = cache.lookup(p, subs[:k])
                if rows is None and patch_shots[p] >= RECORD_AFTER:
                    rows = cache.record(p, mesh, subs[:k], settings, near2, packed, rays)
            if rows is not None:
                vis_weights(ns, ne, mesh.node_area, node_u, mesh.node_child_start, mesh.node_child_count,
                            mesh.node_children, lum, vis_w)
                shoot_rows(rows[0], rows[1], rows[2], rows[4], vis_w, node_u, vrho, mesh.vertex_receiver,
                           d_rad, rays, mixed)
            else:
                shoot(
                    vpos, mesh.vertex_normal, vrho, mesh.vertex_receiver,
                    mesh.node_points, mesh.node_normal, node_org, mesh.node_area,
                    mesh.node_child_start, mesh.node_child_count, mesh.node_children, node_u,
                    subs, k, near2, settings.ray_epsilon,
                    *packed,
                    d_rad, rays, mixed,
                )
            if ones is not None:
                gathered += d_rad
                d_rad *= mesh.vertex_reflectance
        l0, l1 = int(mesh.patch_leaf_start[p]), int(mesh.patch_leaf_stop[p])
        dt = time.perf_counter() - t0  # the visibility mode's part of the shot (what auto compares)
        t_pen0 = time.perf_counter()
        if settings.penumbra != "off" and lights[p]:
            # a light's shot (docs/speed_accuracy.md: the reflectors' shots, many and dim, keep
            # one ray per subsource); both modes flag the same vertices (equal visibility), so
            # this keeps them equal
            flag_neighbours(mesh.element_vertices, mixed, PENUMBRA_RINGS)
            if settings.penumbra == "exact":
                # the clip is exact whatever the piece: a light that sends the same
                # everywhere is clipped whole (its roots), not by its subsources
                l0, l1 = int(mesh.patch_leaf_start[p]), int(mesh.patch_leaf_stop[p])
                u = unshot[l0:l1]
                if CLIP_WHOLE_LIGHTS and np.all(np.abs(u - u[0]) <= 1e-12 * np.abs(u[0])):
                    clip_subs = np.ascontiguousarray(mesh.patch_roots[p], dtype=np.int32)
                else:
                    clip_subs = subs[:k]
                clip_penumbrae(
                    vpos, mesh.vertex_normal, mesh.vertex_reflectance, mesh.vertex_receiver,
                    mesh.node_points, mesh.node_normal, node_org, mesh.node_area,
                    mesh.node_child_start, mesh.node_child_count, mesh.node_children, node_u,
                    clip_subs, len(clip_subs), near2, settings.ray_epsilon, float(settings.penumbra_tolerance),
                    *packed, *parts, lum, received,
                    mixed, d_rad, rays, clips, clip_fallbacks,
                )
            else:
                refine_penumbrae(
                    vpos, mesh.vertex_normal, mesh.vertex_reflectance, mesh.vertex_receiver,
                    mesh.node_points, mesh.node_normal, node_org, mesh.node_area,
                    mesh.node_child_start, mesh.node_child_count, mesh.node_children, node_u,
                    subs, k, near2, settings.ray_epsilon, float(settings.penumbra_tolerance), PENUMBRA_MAX_DEPTH,
                    PENUMBRA_BISECT, PENUMBRA_REACH,
                    *packed, lum, received,
                    mixed, d_rad, rays,
                )
            n_penumbra += int(np.count_nonzero(mixed))
        t_penumbra += time.perf_counter() - t_pen0
        t_vis += time.perf_counter() - t0
        if mode == "auto" and n_tests > 0:
            # the predicted time of the mode just run (before scaling)
            i = 1 if use_hc else 0
            measured[i] += dt
            expected[i] += c_hc if use_hc else c_rays
            scale[i] = measured[i] / expected[i] if expected[i] > 0 else 1.0
        unshot[l0:l1] = 0.0
        patch_shots[p] += 1
        gather_to_elements(mesh.element_vertices, d_rad, unshot if pending is None else pending)
        received += d_rad
        elem_power = mesh.element_area * ((unshot if pending is None else unshot + pending) @ lum)
        shots += 1
        total_rays += int(rays.sum())
        total_subs += k
        if progress is not None:
            progress(first_shot + shots, float(elem_power.sum()) / emitted)
        if observer is not None:
            observer(first_shot + shots, float(elem_power.sum()) / emitted, mesh, mesh.vertex_emission + received)
    if pending is not None:
        unshot += pending
    if not np.all(np.isfinite(received)) or np.any(received < 0):
        raise SolverError("the solution contains negative or non-finite radiosity; please report this scene")
    recorded_rays = cache.rays if cache is not None else 0
    stats.update(shots=shots, rays=total_rays + recorded_rays, subsources=total_subs, residual=residual,
                 time_receive_s=t_vis, time_penumbra_s=t_penumbra, penumbra_vertex_shots=n_penumbra,
                 penumbra_clips=int(clips.sum()), penumbra_clip_fallbacks=int(clip_fallbacks.sum()),
                 rays_recorded=recorded_rays, repeated_shots=cache.repeated if cache is not None else 0,
                 recorded_shots=cache.recorded if cache is not None else 0,
                 shot_rows_peak_bytes=cache.peak if cache is not None else 0)
    if mode != "rays":
        stats.update(hemicube_shots=hc_shots, pretest_visible=int(hc_count[2]),
                     pretest_invisible=int(hc_count[1]), pretest_ambiguous=int(hc_count[0]),
                     hemicube_resolution=int(settings.hemicube_resolution))
    return mesh.vertex_emission + received, stats
