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

from .accel import BSPTree, build_bsp
from .errors import SolverError
from .kernels.shoot import gather_to_elements, node_unshot, select_subsources, shoot
from .meshing import LUMINANCE, ReceiverMesh, build_receiver_mesh
from .scene import FACE_KIND_SURFACE, Scene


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
    """Longest subsource edge (m); default: 4 x max_edge."""
    near_distance: float = 1.0
    """Normalised distance (distance / sqrt(area)) below which a subsource is split
    further for that receiver (thesis §3.4 ii uses 0.3 for the hemicube)."""
    crease_angle: float = 20.0
    """Degrees; vertices are split where faces meet at a larger angle."""
    ray_epsilon: float | None = None
    """Ray end-point margin (m); default: 1e-8 x scene diagonal."""
    bsp_seed: int = 0

    def resolved(self, scene: Scene) -> "Settings":
        s = Settings(**asdict(self))
        diag = scene.scene_diagonal() or 1.0
        if s.max_edge is None:
            s.max_edge = diag / 32.0
        if s.max_subsource_edge is None:
            s.max_subsource_edge = 4.0 * s.max_edge
        if s.ray_epsilon is None:
            s.ray_epsilon = 1e-8 * diag
        for name in ("max_edge", "max_subsource_edge", "ray_epsilon"):
            v = getattr(s, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise SolverError(f"setting {name} must be a positive length in metres, got {v!r}")
        if not (0 < s.tolerance < 1):
            raise SolverError(f"setting tolerance must lie in (0, 1), got {s.tolerance!r}")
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


def build_occluders(scene: Scene, seed: int = 0) -> BSPTree:
    """BSP tree of every surface triangle (lights do not occlude)."""
    surf = scene.face_kind[scene.triangle_face] == FACE_KIND_SURFACE
    return build_bsp(scene.points, np.ascontiguousarray(scene.triangles[surf]), seed=seed)


def solve(scene: Scene, settings: Settings | None = None, *, progress=None) -> Solution:
    """Mesh the scene and shoot until the unshot power is below the tolerance.

    ``progress(shot, residual)`` is called after every shot when given.
    """
    settings = (settings or Settings()).resolved(scene)
    t0 = time.perf_counter()
    mesh = build_receiver_mesh(
        scene,
        settings.max_edge,
        crease_angle_deg=settings.crease_angle,
        max_subsource_power=settings.max_subsource_power,
    )
    t_mesh = time.perf_counter()
    bsp = build_occluders(scene, settings.bsp_seed)
    t_bsp = time.perf_counter()
    radiosity, stats = shoot_progressive(mesh, bsp, settings, progress=progress)
    t_end = time.perf_counter()
    stats.update(
        time_mesh_s=t_mesh - t0,
        time_bsp_s=t_bsp - t_mesh,
        time_shoot_s=t_end - t_bsp,
        vertices=mesh.n_vertices,
        elements=mesh.n_elements,
        bsp_nodes=int(bsp.n_nodes),
        bsp_references=int(bsp.n_references),
        occluder_triangles=int(bsp.v0.shape[0]),
    )
    return Solution(mesh=mesh, radiosity=radiosity, settings=settings, stats=stats)


def shoot_progressive(mesh: ReceiverMesh, bsp: BSPTree, settings: Settings, *, progress=None):
    """The shooting loop on a ready mesh and BSP tree; returns (radiosity, stats)."""
    E = mesh.n_elements
    V = mesh.n_vertices
    unshot = mesh.element_emission.copy()
    received = np.zeros((V, 3))
    d_rad = np.zeros((V, 3))
    rays = np.zeros(V, np.int64)
    node_u = np.zeros((mesh.node_area.shape[0], 3))
    subs = np.empty(max(1, mesh.node_area.shape[0]), np.int32)
    lum = LUMINANCE.copy()
    patch_start = mesh.patch_leaf_start.astype(np.int64)
    elem_power = mesh.element_area * (unshot @ lum)
    emitted = float(elem_power.sum())
    stats = dict(shots=0, rays=0, subsources=0, emitted_power_w=emitted, residual=0.0, converged=True)
    if E == 0 or emitted <= 0.0:
        stats["residual"] = 0.0
        return mesh.vertex_emission.copy(), stats
    max_power = settings.max_subsource_power * emitted
    near2 = settings.near_distance**2
    vpos = mesh.vertex_sample
    shots = 0
    total_rays = 0
    total_subs = 0
    residual = 1.0
    while True:
        patch_power = np.add.reduceat(elem_power, patch_start) if patch_start.size else np.zeros(0)
        residual = float(patch_power.sum()) / emitted
        if residual < settings.tolerance:
            break
        if shots >= settings.max_shots:
            stats["converged"] = False
            break
        p = int(np.argmax(patch_power))
        ns, ne = int(mesh.patch_node_start[p]), int(mesh.patch_node_stop[p])
        node_unshot(ns, ne, mesh.node_leaf_start, mesh.node_leaf_stop, mesh.element_area, unshot, mesh.node_area, node_u)
        k = select_subsources(
            mesh.patch_roots[p], mesh.node_area, mesh.node_edge, node_u,
            mesh.node_child_start, mesh.node_child_count, mesh.node_children,
            lum, max_power, settings.max_subsource_edge, subs,
        )
        shoot(
            vpos, mesh.vertex_normal, mesh.vertex_reflectance, mesh.vertex_receiver,
            mesh.node_points, mesh.node_normal, mesh.node_centroid, mesh.node_area,
            mesh.node_child_start, mesh.node_child_count, mesh.node_children, node_u,
            subs, k, near2, settings.ray_epsilon,
            bsp.node_plane, bsp.node_front, bsp.node_back, bsp.node_first, bsp.node_count, bsp.node_tris,
            bsp.v0, bsp.e1, bsp.e2,
            d_rad, rays,
        )
        l0, l1 = int(mesh.patch_leaf_start[p]), int(mesh.patch_leaf_stop[p])
        unshot[l0:l1] = 0.0
        gather_to_elements(mesh.element_vertices, d_rad, unshot)
        received += d_rad
        elem_power = mesh.element_area * (unshot @ lum)
        shots += 1
        total_rays += int(rays.sum())
        total_subs += k
        if progress is not None:
            progress(shots, float(elem_power.sum()) / emitted)
    if not np.all(np.isfinite(received)) or np.any(received < 0):
        raise SolverError("the solution contains negative or non-finite radiosity; please report this scene")
    stats.update(shots=shots, rays=total_rays, subsources=total_subs, residual=residual)
    return mesh.vertex_emission + received, stats
