"""An independent reference: irradiance and radiosity at given points of a scene, by Radiance.

The scene's triangles (metres, as :func:`radiosity_usd.io.usd_reader.read_stage`
reads them) become Radiance polygons: reflectors ``plastic`` with no specular part
(Lambertian, reflectance rho), emitters ``light`` (their radiance L_e, one-sided
along the face's right-hand normal, two-sided when the face is double-sided), and
occluder-only faces ``plastic`` black.  ``rtrace -I`` then gives the irradiance E at
every point, looking along its normal, with the ambient calculation uncached
(``-aa 0``, so no interpolation between points) and enough bounces and divisions
for the residual to vanish; direct light from area sources is sampled finely.
The radiosity is B = rho E + pi L_e.  Nothing here shares code with the solver:
only the geometry reader.

pyradiance (``pip install '.[reference]'``) ships the Radiance binaries.  This is a
benchmark and slow-test dependency, never a runtime one.
"""

from __future__ import annotations

import math
import os
import tempfile
import numpy as np

#: rtrace options: a path tracer with next-event estimation.  One ambient ray per bounce
#: (``-ad 1``, no cache: ``-aa 0``, every point on its own) up to 24 bounces and a weight
#: of 1e-6 (``-lw 1e-4 -lr -12`` lost 0.7 % of a closed room's energy:
#: tests/test_reference_harness.py); area sources cut into partitions of at most a fifth
#: of their distance (``-ds 0.2``: as precise as 0.01 per path here, ten times faster),
#: each sampled once with full jitter, no shadow threshold; ``-u+`` uncorrelated, so
#: repeated rays are independent samples of the same point
RTRACE_PARAMS = ("-ab", "24", "-ad", "1", "-as", "0", "-aa", "0", "-lw", "1e-6", "-lr", "-24",
                 "-ds", "0.2", "-dj", "1", "-dt", "0", "-dc", "1", "-dr", "0", "-st", "0", "-ss", "0", "-u+")

#: paths per point: the value is their mean, its spread their standard error
REPEATS = 1024


def _polygon(name: str, material: str, corners: np.ndarray) -> str:
    coords = " ".join(f"{c:.9g}" for c in corners.reshape(-1))
    return f"{material} polygon {name}\n0\n0\n{corners.size}\n{coords}\n"


def radiance_scene(scene) -> str:
    """The ``.rad`` text of ``scene`` (a :class:`radiosity_usd.scene.Scene`)."""
    from radiosity_usd.scene import FACE_KIND_OCCLUDER

    out = []
    materials = {}

    def material(kind: str, rgb) -> str:
        key = (kind, tuple(round(float(x), 12) for x in rgb))
        if key not in materials:
            name = f"m{len(materials)}"
            if kind == "light":
                out.append(f"void light {name}\n0\n0\n3 {rgb[0]:.12g} {rgb[1]:.12g} {rgb[2]:.12g}\n")
            else:
                out.append(f"void plastic {name}\n0\n0\n5 {rgb[0]:.12g} {rgb[1]:.12g} {rgb[2]:.12g} 0 0\n")
            materials[key] = name
        return materials[key]

    # emitters as their whole face polygons: Radiance samples a triangular source less
    # accurately than the polygon it came from (a square light cut in two lost half its
    # light in a penumbra)
    for f in np.nonzero(np.any(scene.face_emission > 0, axis=1))[0]:
        corners = scene.points[scene.face_vertices[scene.face_offsets[f]:scene.face_offsets[f + 1]]]
        m = material("light", scene.face_emission[f])
        out.append(_polygon(f"f{f}", m, corners))
        if scene.face_double_sided[f]:
            out.append(_polygon(f"f{f}b", m, corners[::-1]))
    for t, tri in enumerate(scene.triangles):
        f = int(scene.triangle_face[t])
        if np.any(scene.face_emission[f] > 0):
            continue  # an emitting surface's own reflection is left out (reference emitters do not reflect)
        rho = np.zeros(3) if int(scene.face_kind[f]) == FACE_KIND_OCCLUDER else scene.face_reflectance[f]
        out.append(_polygon(f"t{t}", material("plastic", rho), scene.points[tri]))
    return "".join(out)


def irradiance(scene, points: np.ndarray, normals: np.ndarray, *, offset: float = 1e-6,
               params=RTRACE_PARAMS, repeats: int = REPEATS, nproc: int | None = None):
    """``(mean, standard_error)``, each (n, 3): irradiance (W m^-2) at ``points`` (n, 3,
    metres) facing ``normals`` (n, 3), over ``repeats`` independent rays per point."""
    import pyradiance as pr

    pts = np.asarray(points, np.float64)
    nrm = np.asarray(normals, np.float64)
    nrm = nrm / np.linalg.norm(nrm, axis=1, keepdims=True)
    with tempfile.TemporaryDirectory(prefix="radiosity_usd-radiance-") as d:
        rad_path = os.path.join(d, "scene.rad")
        with open(rad_path, "w") as f:
            f.write(radiance_scene(scene))
        octree = os.path.join(d, "scene.oct")
        with open(octree, "wb") as f:
            f.write(pr.oconv(rad_path, warning=False))
        rays = np.repeat(np.concatenate([pts + offset * nrm, nrm], axis=1), repeats, axis=0)
        text = "\n".join(" ".join(f"{v:.12g}" for v in r) for r in rays) + "\n"
        got = pr.rtrace(text.encode(), octree, header=False, irradiance=True, outform="a",
                        params=list(params), nproc=nproc or os.cpu_count())
    vals = np.array(got.decode().split(), np.float64)
    if vals.size != 3 * rays.shape[0]:
        raise RuntimeError(f"rtrace returned {vals.size // 3} values for {rays.shape[0]} rays")
    vals = vals.reshape(pts.shape[0], repeats, 3)
    se = vals.std(axis=1, ddof=1) / math.sqrt(repeats) if repeats > 1 else np.zeros((pts.shape[0], 3))
    return vals.mean(axis=1), se


def radiosity(scene, points, normals, faces, **kwargs):
    """``(B, standard_error)``, each (n, 3): radiosity B = rho E + pi L_e (W m^-2) at
    ``points`` on scene ``faces`` (n,)."""
    faces = np.asarray(faces, np.int64)
    e, se = irradiance(scene, points, normals, **kwargs)
    rho = scene.face_reflectance[faces]
    return rho * e + math.pi * scene.face_emission[faces], rho * se
