"""Read what a renderer needs from a (baked) stage: triangles, vertex radiance, cameras.

All matrices use USD's row-vector convention (``p' = [p, 1] @ M``) and the
OpenGL clip-space convention of ``Gf.Frustum.ComputeProjectionMatrix``.
Lengths are stage units (the renderer does not need metres).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np
from pxr import Gf, Usd, UsdGeom

from ..errors import RadiosityError, SceneError

RADIANCE_PRIMVAR = "radiosity:radiance"


@dataclass
class ViewMeshes:
    points: np.ndarray  # (N, 3) world, stage units
    triangles: np.ndarray  # (T, 3) int32
    colors: np.ndarray  # (N, 3) linear radiance (or displayColor when no radiance primvar)
    double_sided: np.ndarray  # (T,) bool; triangles are wound so the right-hand rule gives the front
    up_axis: str
    meters_per_unit: float
    mesh_count: int
    prim_ranges: list  # (prim path, first point, end point) per mesh, in point order


def open_stage(path) -> Usd.Stage:
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise SceneError(f"cannot open {path}: no such file")
    try:
        stage = Usd.Stage.Open(path, Usd.Stage.LoadAll)
    except Exception as e:  # pxr raises Tf.ErrorException
        raise SceneError(f"cannot open {path}: {str(e).strip().splitlines()[-1] if str(e).strip() else e}") from None
    if stage is None:
        raise SceneError(f"cannot open {path}: not a USD stage")
    return stage


def read_view_meshes(stage: Usd.Stage, time: float | None = None, *, primvar: str = RADIANCE_PRIMVAR) -> ViewMeshes:
    """Every visible, renderable mesh with a vertex-interpolated ``primvar`` (or
    ``displayColor``), triangulated by fans (baked meshes are triangles already)."""
    tc = Usd.TimeCode.Default() if time is None else Usd.TimeCode(time)
    pts, tris, cols, ranges, sides = [], [], [], [], []
    base = 0
    count = 0
    it = iter(Usd.PrimRange(stage.GetPseudoRoot(), Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)))
    for prim in it:
        img = UsdGeom.Imageable(prim)
        if img and (
            img.ComputeVisibility(tc) == UsdGeom.Tokens.invisible
            or img.ComputePurpose() in (UsdGeom.Tokens.guide, UsdGeom.Tokens.proxy)
        ):
            it.PruneChildren()
            continue
        if not prim.IsA(UsdGeom.Mesh):
            continue
        mesh = UsdGeom.Mesh(prim)
        p = mesh.GetPointsAttr().Get(tc)
        counts = mesh.GetFaceVertexCountsAttr().Get(tc)
        idx = mesh.GetFaceVertexIndicesAttr().Get(tc)
        if not p or not counts or not idx:
            continue
        p = np.asarray(p, np.float64)
        api = UsdGeom.PrimvarsAPI(prim)
        pv = api.GetPrimvar(primvar)
        if not pv or not pv.HasValue():
            pv = api.GetPrimvar("displayColor")
        values = pv.ComputeFlattened(tc) if pv and pv.HasValue() else None
        if values is None or pv.GetInterpolation() not in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying):
            col = np.full((p.shape[0], 3), 0.18)
        else:
            col = np.asarray(values, np.float64).reshape(-1, 3)
            if col.shape[0] != p.shape[0]:
                raise RadiosityError(f"{prim.GetPath()}: {pv.GetName()} has {col.shape[0]} values for {p.shape[0]} points")
        M = np.array(mesh.ComputeLocalToWorldTransform(tc), np.float64)
        w = np.c_[p, np.ones(p.shape[0])] @ M
        counts = np.asarray(counts, np.int64)
        idx = np.asarray(idx, np.int64)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        fan = []
        for k in range(1, int(counts.max()) - 1 if counts.size else 0):
            sel = counts > k + 1
            s = starts[sel]
            fan.append(np.stack([idx[s], idx[s + k], idx[s + k + 1]], axis=1))
        if not fan:
            continue
        t = np.concatenate(fan)
        # the front by USD's rules: orientation, and a mirroring transform flips it back
        flip = (mesh.GetOrientationAttr().Get(tc) == UsdGeom.Tokens.leftHanded) != (np.linalg.det(M[:3, :3]) < 0)
        if flip:
            t = t[:, ::-1]
        sides.append(np.full(t.shape[0], bool(mesh.GetDoubleSidedAttr().Get(tc))))
        pts.append(w[:, :3])
        cols.append(col)
        tris.append(t + base)
        ranges.append((str(prim.GetPath()), base, base + p.shape[0]))
        base += p.shape[0]
        count += 1
    if count == 0:
        raise SceneError(f"{stage.GetRootLayer().identifier}: no visible meshes to render")
    return ViewMeshes(
        points=np.ascontiguousarray(np.concatenate(pts)),
        triangles=np.ascontiguousarray(np.concatenate(tris).astype(np.int32)),
        colors=np.ascontiguousarray(np.concatenate(cols)),
        double_sided=np.concatenate(sides),
        up_axis=str(UsdGeom.GetStageUpAxis(stage)),
        meters_per_unit=float(UsdGeom.GetStageMetersPerUnit(stage)),
        mesh_count=count,
        prim_ranges=ranges,
    )


def camera_matrices(stage: Usd.Stage, prim_path: str, aspect: float, time: float | None = None):
    """(view, projection) of a ``UsdGeom.Camera``, its window fitted into an image of
    ``aspect`` = width / height (the camera's whole window stays visible)."""
    prim = stage.GetPrimAtPath(prim_path)
    if not prim or not prim.IsA(UsdGeom.Camera):
        raise SceneError(f"{prim_path}: no UsdGeom.Camera at this path")
    tc = Usd.TimeCode.Default() if time is None else Usd.TimeCode(time)
    cam = UsdGeom.Camera(prim).GetCamera(tc)
    h, v = cam.horizontalAperture, cam.verticalAperture
    if h <= 0 or v <= 0:
        raise SceneError(f"{prim_path}: camera aperture must be positive")
    if aspect > h / v:
        cam.horizontalAperture = v * aspect
    else:
        cam.verticalAperture = h / aspect
    fr = cam.frustum
    return np.array(fr.ComputeViewMatrix(), np.float64), np.array(fr.ComputeProjectionMatrix(), np.float64)


def camera_aspect(stage: Usd.Stage, prim_path: str) -> float:
    prim = stage.GetPrimAtPath(prim_path)
    if not prim or not prim.IsA(UsdGeom.Camera):
        raise SceneError(f"{prim_path}: no UsdGeom.Camera at this path")
    cam = UsdGeom.Camera(prim).GetCamera(Usd.TimeCode.Default())
    return cam.horizontalAperture / cam.verticalAperture


def first_camera(stage: Usd.Stage) -> str | None:
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.Camera):
            return str(prim.GetPath())
    return None


def auto_camera(points: np.ndarray, up_axis: str, aspect: float, fov_y_deg: float = 40.0):
    """A perspective camera framing the bounding sphere of ``points`` from a raised
    three-quarter view; returns (view, projection)."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    centre = 0.5 * (lo + hi)
    radius = max(0.5 * float(np.linalg.norm(hi - lo)), 1e-9)
    up = np.array([0.0, 0.0, 1.0]) if up_axis.upper() == "Z" else np.array([0.0, 1.0, 0.0])
    if up_axis.upper() == "Z":
        direction = np.array([0.55, -1.0, 0.45])
    else:
        direction = np.array([0.55, 0.45, 1.0])
    direction /= np.linalg.norm(direction)
    fov = math.radians(fov_y_deg)
    fit = min(fov, 2 * math.atan(math.tan(fov / 2) * aspect))
    dist = radius / math.sin(fit / 2)
    eye = centre + direction * dist
    frustum = Gf.Frustum()
    frustum.SetPerspective(fov_y_deg, aspect, max(dist - 2 * radius, dist * 1e-3), dist + 2 * radius)
    m = Gf.Matrix4d().SetLookAt(Gf.Vec3d(*eye), Gf.Vec3d(*centre), Gf.Vec3d(*up))
    return np.array(m, np.float64), np.array(frustum.ComputeProjectionMatrix(), np.float64)


def read_radiance_by_prim(stage: Usd.Stage, time: float | None = None, *, primvar: str = RADIANCE_PRIMVAR) -> dict:
    """``{mesh prim path: (n, 3) radiance}`` for every mesh that carries ``primvar``."""
    tc = Usd.TimeCode.Default() if time is None else Usd.TimeCode(time)
    out = {}
    for prim in Usd.PrimRange(stage.GetPseudoRoot(), Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)):
        if not prim.IsA(UsdGeom.Mesh):
            continue
        pv = UsdGeom.PrimvarsAPI(prim).GetPrimvar(primvar)
        if pv and pv.HasValue():
            out[str(prim.GetPath())] = np.asarray(pv.ComputeFlattened(tc), np.float64).reshape(-1, 3)
    return out
