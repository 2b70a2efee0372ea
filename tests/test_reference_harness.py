"""The independent reference (Radiance, ``benchmarks/radiance_reference.py``) checked on
scenes whose answer is known: the exact penumbra of a blocker, and the energy balance of a
closed room (every watt emitted is absorbed, after any number of bounces).

Slow, and only where pyradiance is installed (``pip install '.[reference]'``)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def rr():
    pytest.importorskip("pyradiance")
    import radiance_reference

    return radiance_reference


def test_radiance_gives_the_exact_penumbra_of_a_blocker(rr):
    from radiosity_usd.io.usd_reader import read_stage
    from radiosity_usd.scenes.samples import emitter_with_blocker_irradiance

    scene = read_stage(ROOT / "samples" / "emitter_blocker.usda")
    xy = np.random.default_rng(3).uniform(-1.4, 1.4, (60, 2))
    pts = np.c_[xy, np.ones(len(xy))]
    e, se = rr.irradiance(scene, pts, np.tile([0, 0, -1.0], (len(xy), 1)), repeats=256)
    exact = emitter_with_blocker_irradiance(xy, emission=float(scene.face_emission.max()))
    z = (e[:, 1] - exact[:, 1]) / np.maximum(se[:, 1], 1e-3 * exact[:, 1].max())
    assert np.mean(np.abs(z)) < 1.5  # the errors are the reference's own noise (|z| ~ 0.8)
    assert np.abs(e[:, 1] - exact[:, 1]).max() < 0.05 * exact[:, 1].max()
    assert se[:, 1].max() < 0.02 * exact[:, 1].max()


def closed_room(rho=0.7, le=1.0, h=0.15):
    """A unit box, every wall reflecting rho, a non-reflecting light in a hole of the ceiling."""
    from radiosity_usd.scene import scene_from_polygons

    pts, faces, refl, emit = [], [], [], []

    def quad(c, light=False):
        i = len(pts)
        pts.extend(c)
        faces.append([i, i + 1, i + 2, i + 3])
        refl.append([0.0] * 3 if light else [rho] * 3)
        emit.append([le] * 3 if light else [0.0] * 3)

    quad([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)])
    quad([(0, 0, 0), (0, 0, 1), (1, 0, 1), (1, 0, 0)])
    quad([(0, 1, 0), (1, 1, 0), (1, 1, 1), (0, 1, 1)])
    quad([(0, 0, 0), (0, 1, 0), (0, 1, 1), (0, 0, 1)])
    quad([(1, 0, 0), (1, 0, 1), (1, 1, 1), (1, 1, 0)])
    a, b = 0.5 - h, 0.5 + h
    for x0, x1, y0, y1 in [(0, 1, 0, a), (0, 1, b, 1), (0, a, a, b), (b, 1, a, b)]:
        quad([(x0, y0, 1), (x0, y1, 1), (x1, y1, 1), (x1, y0, 1)])
    quad([(a, a, 1), (a, b, 1), (b, b, 1), (b, a, 1)], light=True)
    return scene_from_polygons(np.array(pts, float), faces, reflectance=refl, emission=emit), math.pi * le * (2 * h) ** 2


def test_radiance_keeps_the_energy_of_a_closed_room(rr):
    from radiosity_usd.geometry import face_normals

    scene, emitted = closed_room()
    normals = face_normals(scene.points, scene.face_offsets, scene.face_vertices)
    n = 16
    u = (np.arange(n) + 0.5) / n
    pts, nrm, weight, light = [], [], [], []
    for f in range(scene.n_faces):
        c = scene.points[scene.face_vertices[scene.face_offsets[f]:scene.face_offsets[f + 1]]]
        e1, e2 = c[1] - c[0], c[3] - c[0]
        area = float(np.linalg.norm(np.cross(e1, e2)))
        for s in u:
            for t in u:
                pts.append(c[0] + s * e1 + t * e2)
                nrm.append(normals[f])
                weight.append(area / n / n)
                light.append(bool(scene.face_emission[f].max() > 0))
    pts, nrm, weight, light = map(np.array, (pts, nrm, weight, light))
    e, se = rr.irradiance(scene, pts, nrm, repeats=32)
    absorb = np.where(light, 1.0, 1.0 - scene.face_reflectance[0, 1])  # the light absorbs all it receives
    absorbed = float((absorb * weight * e[:, 1]).sum())
    noise = math.sqrt(float(((absorb * weight * se[:, 1]) ** 2).sum()))
    # midpoint quadrature on 16 x 16 points a face: within 0.3 % (it is 0.7 % on 8 x 8)
    assert abs(absorbed / emitted - 1.0) < 0.003 + 3 * noise / emitted, (absorbed / emitted, noise / emitted)


def _light_by_a_wall():
    """A 2 x 2 m ceiling (z = 1, facing down) with a 0.5 m light tile flush in it against
    the wall x = 0 (facing +x), and a second tile in the middle of the ceiling."""
    from radiosity_usd.scene import scene_from_polygons

    pts = np.array([[0, 0, 1], [2, 0, 1], [2, 2, 1], [0, 2, 1],  # ceiling
                    [0, 0.5, 0.999999], [0.5, 0.5, 0.999999], [0.5, 1.0, 0.999999], [0, 1.0, 0.999999],  # light
                    [1.2, 1.2, 0.999999], [1.6, 1.2, 0.999999], [1.6, 1.6, 0.999999], [1.2, 1.6, 0.999999],
                    [0, 0, 0], [0, 2, 0], [0, 2, 1], [0, 0, 1]], float)  # wall
    faces = [[0, 3, 2, 1], [4, 7, 6, 5], [8, 11, 10, 9], [12, 13, 14, 15]]
    # a black ceiling: the wall's irradiance is the lights' alone
    return scene_from_polygons(pts, faces, reflectance=[[0.0] * 3, [0.0] * 3, [0.0] * 3, [0.6] * 3],
                               emission=[[0.0] * 3, [1.0] * 3, [1.0] * 3, [0.0] * 3])


def test_radiance_misses_a_light_at_the_foot_of_a_wall_point_and_those_points_are_left_out(rr):
    """benchmarks/accuracy.near_lights: on the wall 2.5e-5 m below the edge of a light that
    touches it, the light's form factor is 0.5 (Baum, and the half-plane limit), but rtrace
    sees almost none of it, within a standard error that does not show it; 1e-2 m lower it
    agrees.  Such points are left out of the comparisons, points by the light in the
    middle of the ceiling are not."""
    import accuracy
    from radiosity_usd.formfactors import analytic

    scene = _light_by_a_wall()
    lights = scene.points[[4, 7, 6, 5]], scene.points[[8, 11, 10, 9]]
    n = np.array([[1.0, 0.0, 0.0]])
    for depth, agrees in ((2.5e-5, False), (1e-2, True)):
        p = np.array([[0.0, 0.75, 1.0 - depth]])
        f = [analytic(p, n, q)[0] for q in lights]
        assert depth > 1e-3 or f[0] == pytest.approx(0.5, rel=1e-3)
        exact = math.pi * sum(f)  # irradiance from radiance 1: pi F, nothing in the way
        e, se = rr.irradiance(scene, p, n, repeats=4096)
        if agrees:
            assert abs(e[0, 0] - exact) < 4 * se[0, 0] + 0.02 * exact
        else:
            assert e[0, 0] < 0.3 * exact and se[0, 0] < 0.1 * exact  # wrong, and confident
    pts = np.array([[0.0, 0.75, 1.0 - 2.5e-5],  # the wall under the light's edge
                    [2e-5, 1.0 + 2e-5, 1.0],  # the ceiling beside the wall and the light
                    [1.2 - 2e-5, 1.4, 1.0],  # the ceiling beside the middle light
                    [0.0, 0.75, 0.5]])  # the wall, far below
    assert accuracy.near_lights(scene, pts).tolist() == [True, True, False, False]
