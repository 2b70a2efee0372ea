"""Values that live on the input surfaces, evaluated at points of the refined mesh.

Every vertex the mesher makes lies exactly on one input face (meshing bisects
the face's own triangles), so any value given at the face's corners (a
``faceVarying`` or ``vertex`` primvar such as ``st`` or ``normals``) is carried to
it by the barycentric coordinates of the vertex in the face triangle that holds
it: :func:`interpolate_corner_values`.  Textured reflectance is the texture
sampled at the interpolated ``st``: :func:`texture_reflectance`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .kernels.surface import locate, sample_bilinear, triangle_corners
from .scene import Scene


@dataclass
class SurfaceLocation:
    """Where points lie on the input faces."""

    triangle: np.ndarray  # (n,) int64 triangle of Scene.triangles, -1: none
    bary: np.ndarray  # (n, 3) barycentric coordinates in it
    corners: np.ndarray  # (n, 3) int64 face-corner indices (into Scene.face_vertices) of that triangle


def locate_in_mesh(points, face_offsets, face_vertices, triangles, triangle_face,
                   positions: np.ndarray, faces: np.ndarray) -> SurfaceLocation:
    """Locate points on the given faces of a polygon mesh (CSR faces, their triangulation)."""
    positions = np.ascontiguousarray(positions, np.float64).reshape(-1, 3)
    faces = np.ascontiguousarray(faces, np.int64).ravel()
    triangles = np.asarray(triangles, np.int64)
    triangle_face = np.asarray(triangle_face, np.int64)
    F = len(face_offsets) - 1
    order = np.argsort(triangle_face, kind="stable").astype(np.int64)
    start = np.zeros(F + 1, np.int64)
    np.cumsum(np.bincount(triangle_face, minlength=F), out=start[1:])
    n = positions.shape[0]
    tri = np.empty(n, np.int64)
    bary = np.empty((n, 3), np.float64)
    if n:
        locate(np.asarray(points, np.float64), triangles, start, order, positions, faces, tri, bary)
    tri_corner = triangle_corners(np.asarray(face_offsets, np.int64), np.asarray(face_vertices, np.int64),
                                  triangles, triangle_face)
    corners = np.where(tri[:, None] >= 0, tri_corner[np.maximum(tri, 0)], -1) if n else np.zeros((0, 3), np.int64)
    return SurfaceLocation(tri, bary, corners)


def locate_on_faces(scene: Scene, positions: np.ndarray, faces: np.ndarray) -> SurfaceLocation:
    """Locate world points (metres) on the given faces of ``scene``."""
    return locate_in_mesh(scene.points, scene.face_offsets, scene.face_vertices, scene.triangles,
                          scene.triangle_face, positions, faces)


def interpolate_corner_values(loc: SurfaceLocation, corner_values: np.ndarray) -> np.ndarray:
    """Values given per face corner (C, k) at the located points (n, k)."""
    v = np.asarray(corner_values, np.float64)
    flat = v.reshape(v.shape[0], -1)
    ok = loc.triangle >= 0
    out = np.full((loc.triangle.shape[0], flat.shape[1]), np.nan)
    c = loc.corners[ok]
    b = loc.bary[ok]
    out[ok] = b[:, 0:1] * flat[c[:, 0]] + b[:, 1:2] * flat[c[:, 1]] + b[:, 2:3] * flat[c[:, 2]]
    return out.reshape((-1,) + v.shape[1:])


def texture_reflectance(scene: Scene, positions: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reflectance of textured faces at world points on them.

    Returns ``(mask, rho)``: ``mask`` (n,) marks the points on a textured face
    with texture coordinates, ``rho`` (mask.sum(), 3) their reflectance.
    """
    faces = np.asarray(faces, np.int64).ravel()
    tex_of = scene.face_texture[faces] if faces.size else np.zeros(0, np.int32)
    mask = tex_of >= 0
    if not mask.any():
        return mask, np.zeros((0, 3))
    idx = np.flatnonzero(mask)
    loc = locate_on_faces(scene, np.asarray(positions)[idx], faces[idx])
    st = interpolate_corner_values(loc, scene.corner_st)
    ok = np.all(np.isfinite(st), axis=1)
    rho = np.empty((idx.shape[0], 3))
    for t in np.unique(tex_of[idx]):
        tex = scene.textures[int(t)]
        sel = (tex_of[idx] == t) & ok
        if sel.any():
            s1 = np.c_[st[sel], np.ones(int(sel.sum()))] @ tex.st_transform.T
            out = np.empty((int(sel.sum()), 3))
            sample_bilinear(tex.image, np.ascontiguousarray(s1[:, :2]), tex.wrap_s, tex.wrap_t, out)
            rho[sel] = out
        miss = (tex_of[idx] == t) & ~ok
        rho[miss] = scene.face_reflectance[faces[idx][miss]]
    return mask, rho


def apply_textures(scene: Scene, mesh) -> int:
    """Overwrite ``mesh.vertex_reflectance`` on textured faces; returns how many vertices changed."""
    if not getattr(scene, "textures", None):
        return 0
    # the hidden part of a face (under a block) reflects nothing: its texture is not read
    hidden = getattr(mesh, "vertex_hidden", None)
    lit = np.arange(mesh.n_vertices) if hidden is None else np.flatnonzero(~hidden)
    pos = mesh.ref_points[mesh.vertex_point[lit]]
    hit, rho = texture_reflectance(scene, pos, mesh.vertex_face[lit])
    mask = np.zeros(mesh.n_vertices, bool)
    mask[lit[hit]] = True
    if mask.any():
        vr = np.array(mesh.vertex_reflectance, copy=True)
        vr[mask] = rho
        mesh.vertex_reflectance = np.ascontiguousarray(vr)
    return int(mask.sum())
