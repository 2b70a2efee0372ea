"""Penumbra vertices whose subsource centres agree: an emitter and a blocker given as grids of
quads (each emitter quad its own shot, cut into its two triangles), over a receiver whose
exact irradiance is known (``radiosity_usd.scenes.samples.emitter_with_blocker_irradiance``).

With rays to the subsource centres alone, a vertex that sees a strip along a quad's edge
past the blocker, while every centre is hidden, counts as in umbra (and the mirror case as
lit): 1,546 of 1,872 receiver vertices were more than 0.1 % off, the worst 24 %.  The rays
to the light's corners (``radiosity_usd.kernels.shoot.flag_corner_shadows``) find them."""

from __future__ import annotations

import numpy as np
import pytest

from radiosity_usd.scene import scene_from_polygons
from radiosity_usd.scenes.shadow_scenes import _quad_grid
from radiosity_usd.scenes.samples import emitter_with_blocker_irradiance
from radiosity_usd.settings import Settings
from radiosity_usd.solve import solve


def _grid(half, z, n, up):
    return _quad_grid(-half, half, -half, half, n, n, z, up=up)


def gridded_blocker_scene(n_emitter=4, n_blocker=4, n_receiver=12, rho=0.5):
    """Emitter (1 m, z = 0, up, L_e = 1/pi), blocker (0.5 m, z = 0.25, both sides black) and
    receiver (3 m, z = 1, down, rho), each an n x n grid of separate quads."""
    emitter, blocker = _grid(0.5, 0.0, n_emitter, True), _grid(0.25, 0.25, n_blocker, True)
    receiver = _grid(1.5, 1.0, n_receiver, False)
    quads = emitter + blocker + receiver
    n_e, n_b = len(emitter), len(blocker)
    scene = scene_from_polygons(
        np.array(quads, float).reshape(-1, 3), [list(range(4 * i, 4 * i + 4)) for i in range(len(quads))],
        reflectance=[[0.0] * 3] * (n_e + n_b) + [[rho] * 3] * len(receiver),
        emission=[[1 / np.pi] * 3] * n_e + [[0.0] * 3] * (n_b + len(receiver)),
        double_sided=[False] * n_e + [True] * n_b + [False] * len(receiver))
    return scene, n_e + n_b


@pytest.mark.parametrize("n_emitter, n_blocker", [(1, 1), (4, 1), (4, 4)])
def test_the_default_bake_is_exact_at_the_vertices_of_a_gridded_blocker_scene(n_emitter, n_blocker):
    scene, first_receiver = gridded_blocker_scene(n_emitter, n_blocker)
    sol = solve(scene, Settings())
    m = sol.mesh
    rec = m.vertex_receiver & (m.vertex_face >= first_receiver)
    p = m.ref_points[m.vertex_point[rec]]
    exact = 0.5 * emitter_with_blocker_irradiance(p[:, :2], emission=1 / np.pi)
    err = np.abs(sol.radiosity[rec] - exact).max() / exact.max()
    assert err < 2e-5, err  # the single-quad scene's own level (penumbra_tolerance): 8.8e-6


def test_without_the_corner_rays_the_gridded_scene_is_not_exact(monkeypatch):
    """The same scene with the corner rays switched off: the test above can fail."""
    from radiosity_usd.solve import hybrid

    monkeypatch.setattr(hybrid, "LIGHT_CORNERS_MAX", 0)
    scene, first_receiver = gridded_blocker_scene(4, 1)
    sol = solve(scene, Settings())
    m = sol.mesh
    rec = m.vertex_receiver & (m.vertex_face >= first_receiver)
    exact = 0.5 * emitter_with_blocker_irradiance(m.ref_points[m.vertex_point[rec]][:, :2], emission=1 / np.pi)
    assert np.abs(sol.radiosity[rec] - exact).max() / exact.max() > 0.05
