"""Penumbra vertices whose subsource centres agree, found by the occluders' shadow volumes.

A vertex is in the shadow volume of an occluder with respect to a light triangle exactly
when the occluder meets the tetrahedron from the vertex to the triangle
(``radiosity_usd.kernels.shadow_clip.source_hidden``, called for every light triangle by
``radiosity_usd.kernels.shoot.flag_hidden_sources``).  Rays to the subsources' centres
alone miss two cases: a vertex that sees a strip along a light quad's edge past a
blocker while every centre is hidden (it counted as in umbra), and a small blocker whose
shadow on the light falls between the centres (it counted as lit).  The references here
are exact and independent of the package: ``tests/exact_reference.py`` (one convex
blocker, polygon clipping and Lambert's contour integral in numpy)."""

from __future__ import annotations

import numpy as np
import pytest

from exact_reference import visible_form_factors
from radiosity_usd.scene import scene_from_polygons
from radiosity_usd.scenes.shadow_scenes import _quad_grid
from radiosity_usd.settings import Settings
from radiosity_usd.solve import solve

RHO = 0.5


def blocker_scene(n_emitter=1, n_blocker=1, blocker=(0.5, 0.0), n_receiver=12):
    """Emitter (1 m square, z = 0, up, L_e = 1/pi), a square blocker (side, x shift; z =
    0.25, both sides black) and receiver (3 m, z = 1, down, RHO), each an n x n grid of
    separate quads."""
    side, shift = blocker
    emitter = _quad_grid(-0.5, 0.5, -0.5, 0.5, n_emitter, n_emitter, 0.0, up=True)
    blk = _quad_grid(shift - side / 2, shift + side / 2, -side / 2, side / 2, n_blocker, n_blocker, 0.25, up=True)
    receiver = _quad_grid(-1.5, 1.5, -1.5, 1.5, n_receiver, n_receiver, 1.0, up=False)
    quads = emitter + blk + receiver
    n_e, n_b = len(emitter), len(blk)
    scene = scene_from_polygons(
        np.array(quads, float).reshape(-1, 3), [list(range(4 * i, 4 * i + 4)) for i in range(len(quads))],
        reflectance=[[0.0] * 3] * (n_e + n_b) + [[RHO] * 3] * len(receiver),
        emission=[[1 / np.pi] * 3] * n_e + [[0.0] * 3] * (n_b + len(receiver)),
        double_sided=[False] * n_e + [True] * n_b + [False] * len(receiver))
    return scene, n_e + n_b


def errors(blocker, settings, n_emitter=1, n_blocker=1):
    """|B - exact| / max exact at the receiver's vertices (at the points the solver
    evaluates them: ``ReceiverMesh.vertex_sample``)."""
    scene, first_receiver = blocker_scene(n_emitter, n_blocker, blocker)
    sol = solve(scene, settings)
    m = sol.mesh
    rec = m.vertex_receiver & (m.vertex_face >= first_receiver)
    p = m.vertex_sample[rec]
    side, shift = blocker
    src = np.array([[-0.5, -0.5, 0], [0.5, -0.5, 0], [0.5, 0.5, 0], [-0.5, 0.5, 0.0]])
    blk = np.array([[shift - side / 2, -side / 2, 0.25], [shift + side / 2, -side / 2, 0.25],
                    [shift + side / 2, side / 2, 0.25], [shift - side / 2, side / 2, 0.25]])
    exact = RHO * visible_form_factors(p, np.tile([0.0, 0.0, -1.0], (p.shape[0], 1)), src, blk)  # pi L_e = 1
    return np.abs(sol.radiosity[rec, 0] - exact) / exact.max()


@pytest.mark.parametrize("n_emitter, n_blocker", [(1, 1), (4, 1), (4, 4)])
def test_the_default_bake_is_exact_at_the_vertices_of_a_gridded_blocker_scene(n_emitter, n_blocker):
    # each emitter quad is its own shot, cut into its two triangles
    assert errors((0.5, 0.0), Settings(), n_emitter, n_blocker).max() < 1e-9


@pytest.mark.parametrize("blocker", [(0.1, 0.3), (0.05, 0.2), (0.2, 0.1)])
@pytest.mark.parametrize("kw", [{}, {"visibility": "hemicube+rays"}, {"max_edge": 0.1}],
                         ids=["default", "hemicube", "two-level"])
def test_a_small_blocker_is_exact_at_every_vertex(blocker, kw):
    assert errors(blocker, Settings(**kw)).max() < 1e-9


def test_without_the_shadow_volumes_the_small_blocker_is_missed(monkeypatch):
    """The test above can fail: with the centre rays alone, vertices that see the blocker's
    shadow fall between the subsources' centres count as lit."""
    from radiosity_usd.solve import hybrid

    monkeypatch.setattr(hybrid, "flag_hidden_sources", lambda *args: None)
    assert errors((0.1, 0.3), Settings()).max() > 1e-2
