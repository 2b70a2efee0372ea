"""Stage -> Scene: meshes, world transforms, units, purpose/visibility,
instancing, UsdPreviewSurface materials and UsdLux area lights.

Public entry point: :func:`read_stage`.  Everything the solver needs is copied
into plain numpy arrays (see :mod:`radiosity_usd.scene` for the contract); pxr
objects never leave this module.

Reading rules, in the order they are applied:

* traversal: ``Usd.PrimRange`` with ``TraverseInstanceProxies(PrimDefaultPredicate)``
  (so references, payloads, current variant selections and native instances are
  all seen); invisible prims and prims of purpose ``guide`` / ``proxy`` are
  pruned with their subtrees, and so is everything under a ``PointInstancer``
  and below its prototype targets (instances of a PointInstancer are not baked);
* time: ``time=None`` reads ``Usd.TimeCode.Default()``; an attribute (including
  an xformOp) that has time samples but no default value is read at its
  earliest time sample instead;
* geometry: world points are ``[p, 1] @ world_from_local`` times ``metersPerUnit``;
  faces of ``leftHanded`` meshes and of meshes under a mirroring transform are
  reversed so that their right-hand normal in world space is the front;
* materials: ``ComputeBoundMaterial`` (purpose ``full``, then ``preview``) on the
  mesh and on its ``materialBind`` GeomSubsets; a UsdPreviewSurface gives
  ``diffuseColor`` (reflectance) and ``emissiveColor`` (radiance, W sr^-1 m^-2);
  otherwise ``primvars:displayColor`` (per-face mean) or ``DEFAULT_REFLECTANCE``;
* lights: ``RectLight`` and ``DiskLight`` (and ``SphereLight`` / ``CylinderLight``, tessellated
  into outward-facing polygons of the same area) become emitting polygons facing their
  local -Z; other light types are reported and ignored;
* ``RadiosityAPI`` (schemas/schema.usda), applied to a prim, covers the meshes and
  lights of the prim and of all its descendants: ``radiosity:exclude = true``
  prunes the subtree (nothing in it is read, and a descendant cannot bring it
  back); every other attribute is resolved per attribute from the nearest prim
  (the mesh or light itself, then its ancestors) that has the API applied and an
  authored value.  ``radiosity:occluderOnly`` makes the mesh's faces
  ``FACE_KIND_OCCLUDER`` (zero reflectance and emission, materials not read);
  ``radiosity:emissionScale`` multiplies the emitted radiance of meshes and
  lights; ``radiosity:maxEdgeLength`` (metres) and ``radiosity:minElementArea``
  (square metres, both independent of ``metersPerUnit``) fill
  ``Scene.face_max_edge`` / ``Scene.face_min_area`` (NaN where unset).
  ``radiosity:*`` attributes on a prim without the API applied are reported and
  ignored.

Warnings go to ``Scene.warnings`` and to ``logging.getLogger("radiosity_usd")``,
one line each, naming the prim.
"""

from __future__ import annotations

import logging
import math
import os
import re
from dataclasses import dataclass, replace

import numpy as np
from pxr import Sdf, Tf, Usd, UsdGeom, UsdLux, UsdShade

from .color import DEFAULT_COLOR_SPACE, blackbody_rgb, color_space, convert_color
from ..errors import RadiosityError, SceneError, SchemaError
from ..geometry import face_quality, polygon_area, triangulate_faces
from ..scene import (
    DEFAULT_REFLECTANCE,
    FACE_KIND_LIGHT,
    FACE_KIND_OCCLUDER,
    FACE_KIND_SURFACE,
    LightInfo,
    MeshInfo,
    Scene,
)

logger = logging.getLogger("radiosity_usd")

#: UsdPreviewSurface fallbacks (UsdPreviewSurface specification, "Inputs").
PREVIEW_SURFACE_DEFAULTS = {"diffuseColor": (0.18, 0.18, 0.18), "emissiveColor": (0.0, 0.0, 0.0)}

#: Largest reflectance kept by ``clamp_reflectance`` (the Scene needs rho < 1).
MAX_CLAMPED_REFLECTANCE = 0.999

_PRIMVAR_READER_PREFIX = "UsdPrimvarReader_"

#: the per-prim API schema (schemas/schema.usda) and its attributes
RADIOSITY_API = "RadiosityAPI"
_API_EXCLUDE = "radiosity:exclude"
_API_ATTRS = {
    # attribute -> key of _PrimOptions
    "radiosity:occluderOnly": "occluder_only",
    "radiosity:maxEdgeLength": "max_edge",
    "radiosity:minElementArea": "min_area",
    "radiosity:emissionScale": "emission_scale",
}


def read_stage(
    source,
    *,
    time: float | None = None,
    clamp_reflectance: bool = False,
    disk_light_segments: int = 32,
) -> Scene:
    """Read a USD stage into a :class:`~radiosity_usd.scene.Scene`.

    source : str | os.PathLike | Usd.Stage
        A USD file (opened with everything loaded) or an already open stage.
    time : float or None
        Time code to read; ``None`` means ``Usd.TimeCode.Default()`` (with the
        earliest time sample for attributes that have no default value).
    clamp_reflectance : bool
        Clamp reflectance into ``[0, 0.999]`` with a warning instead of raising
        :class:`SceneError` for values ``>= 1`` or ``< 0``.
    disk_light_segments : int
        Vertex count of the regular polygon standing in for a DiskLight (its
        area equals the disk's).

    Raises :class:`SceneError` (one line, naming the file or prim) when the file
    cannot be opened or the stage holds invalid geometry or materials.
    """
    if int(disk_light_segments) != disk_light_segments or disk_light_segments < 3:
        raise SchemaError(f"disk_light_segments must be an integer >= 3, got {disk_light_segments!r}")
    if time is not None and not math.isfinite(float(time)):
        raise SchemaError(f"time must be a finite time code or None, got {time!r}")
    stage = _open_stage(source)
    reader = _StageReader(
        stage,
        time=None if time is None else float(time),
        clamp_reflectance=bool(clamp_reflectance),
        disk_light_segments=int(disk_light_segments),
    )
    return reader.read()


# ------------------------------------------------------------------ opening
def _open_stage(source) -> Usd.Stage:
    if isinstance(source, Usd.Stage):
        return source
    if not isinstance(source, (str, os.PathLike)):
        raise SceneError(f"cannot read a USD stage from {type(source).__name__}: pass a file path or a Usd.Stage")
    path = os.fspath(source)
    if not os.path.exists(path):
        raise SceneError(f"cannot open USD file {path}: no such file")
    if not os.path.isfile(path):
        raise SceneError(f"cannot open USD file {path}: not a regular file")
    try:
        stage = Usd.Stage.Open(path, Usd.Stage.LoadAll)
    except Tf.ErrorException as exc:
        raise SceneError(f"cannot open USD file {path}: {_tf_error_text(exc)}") from None
    if stage is None:
        raise SceneError(f"cannot open USD file {path}: USD could not open it as a stage")
    return stage


def _tf_error_text(exc: Exception) -> str:
    """The quoted messages of a ``Tf.ErrorException``, on one line."""
    msgs = re.findall(r" : '(.*?)'\s*(?=\n\s*Error in|\Z)", str(exc), flags=re.S)
    return _one_line("; ".join(msgs) if msgs else str(exc))


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


# ------------------------------------------------------------------ helpers
@dataclass
class _Surface:
    """What a bound material contributes to the faces it covers."""

    diffuse: np.ndarray  # (3,)
    emission: np.ndarray  # (3,)
    diffuse_primvar: str | None = None  # diffuseColor comes from a UsdPrimvarReader of this primvar
    diffuse_texture: int | None = None  # diffuseColor comes from Scene.textures[diffuse_texture]


@dataclass(frozen=True)
class _PrimOptions:
    """``RadiosityAPI`` values resolved for one prim (see the module docstring)."""

    occluder_only: bool = False
    max_edge: float = float("nan")  # metres, NaN: not set
    min_area: float = float("nan")  # square metres, NaN: not set
    emission_scale: float = 1.0


@dataclass
class _Block:
    """One mesh's or light's share of the Scene arrays."""

    points: np.ndarray
    local_points: np.ndarray
    counts: np.ndarray
    vertices: np.ndarray  # local to the block's points
    kind: int
    source_index: np.ndarray
    reflectance: np.ndarray
    emission: np.ndarray
    double_sided: np.ndarray
    triangles: np.ndarray  # local to the block's points
    triangle_face: np.ndarray  # local to the block's faces
    max_edge: float = float("nan")  # metres, for every face of the block
    min_area: float = float("nan")  # square metres, for every face of the block
    texture: np.ndarray | None = None  # (faces,) int32 into Scene.textures, -1 none; None: all -1
    corner_st: np.ndarray | None = None  # (corners, 2) texture coordinates; None: all NaN


def _as_rgb(value) -> np.ndarray | None:
    if value is None:
        return None
    try:
        a = np.asarray(value, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        return None
    if a.size == 1:
        return np.repeat(a, 3)
    if a.size >= 3:
        return a[:3].copy()
    return None


def _matrix(m) -> np.ndarray:
    return np.array(m, dtype=np.float64).reshape(4, 4)


def _transform_points(p: np.ndarray, m: np.ndarray) -> np.ndarray:
    """``[p, 1] @ m`` with the homogeneous divide (a no-op for affine matrices)."""
    out = p @ m[:3, :3] + m[3, :3]
    if not np.array_equal(m[:, 3], [0.0, 0.0, 0.0, 1.0]):
        w = p @ m[:3, 3] + m[3, 3]
        out = out / w[:, None]
    return out


class _StageReader:
    def __init__(self, stage: Usd.Stage, *, time: float | None, clamp_reflectance: bool, disk_light_segments: int):
        self.stage = stage
        self.time = time
        self.tc = Usd.TimeCode.Default() if time is None else Usd.TimeCode(time)
        self.clamp = clamp_reflectance
        self.disk_segments = disk_light_segments
        self.mpu = float(UsdGeom.GetStageMetersPerUnit(stage))
        self.up_axis = str(UsdGeom.GetStageUpAxis(stage))
        self.xform_cache = UsdGeom.XformCache(self.tc)
        self.warnings: list[str] = []
        self._surfaces: dict[str, _Surface | None] = {}
        self._xform_times: dict[Sdf.Path, float | None] = {}
        self._options: dict[Sdf.Path, _PrimOptions] = {}
        self._cs_cache = Usd.ColorSpaceHashCache()
        self.working = self._working_space()
        self.textures: list = []
        self.source_files: list[str] = []
        self._texture_keys: dict[tuple, int | None] = {}

    # ------------------------------------------------------------- plumbing
    def _read_file(self, path: str) -> None:
        """Note a file besides the layers that the bake depends on (``Scene.source_files``)."""
        if path not in self.source_files:
            self.source_files.append(path)

    def warn(self, message: str) -> None:
        line = _one_line(message)
        self.warnings.append(line)
        logger.warning(line)

    def time_for(self, attr: Usd.Attribute) -> Usd.TimeCode:
        """The read time of ``attr``: the requested one, or for ``time=None`` the
        earliest time sample when the attribute has samples but no default."""
        if self.time is not None or not attr or attr.GetNumTimeSamples() == 0:
            return self.tc
        if self._has_default(attr):
            return self.tc
        return Usd.TimeCode(attr.GetTimeSamples()[0])

    def get(self, attr: Usd.Attribute):
        if not attr:
            return None
        value = attr.Get(self.time_for(attr))
        if isinstance(value, Sdf.UnregisteredValue):
            raise SceneError(f"{attr.GetPath()}: the value's type {attr.GetTypeName()!s} is not one USD knows; "
                             "fix the attribute's type")
        return value

    def get_array(self, attr: Usd.Attribute, dtype, what: str):
        """``get`` as a numpy array of ``dtype``; SceneError naming the attribute if it is not one."""
        value = self.get(attr)
        if value is None:
            return None
        try:
            return np.array(value, dtype=dtype)
        except (TypeError, ValueError):
            raise SceneError(f"{attr.GetPath()}: {what} is not numeric (type {attr.GetTypeName()!s}); "
                             "fix the attribute") from None

    def world_from_local(self, prim: Usd.Prim) -> np.ndarray:
        if self.time is None:
            t = self._xform_sample_time(prim)
            if t is not None:
                return _matrix(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode(t)))
        return _matrix(self.xform_cache.GetLocalToWorldTransform(prim))

    def _xform_sample_time(self, prim: Usd.Prim) -> float | None:
        """Earliest time sample of any xformOp on ``prim`` or its ancestors that has no default value."""
        path = prim.GetPath()
        if path in self._xform_times:
            return self._xform_times[path]
        best = None
        xf = UsdGeom.Xformable(prim)
        if xf:
            for op in xf.GetOrderedXformOps():
                attr = op.GetAttr()
                if attr.GetNumTimeSamples() and not self._has_default(attr):
                    t0 = attr.GetTimeSamples()[0]
                    best = t0 if best is None else min(best, t0)
        parent = prim.GetParent()
        if parent and not parent.IsPseudoRoot():
            up = self._xform_sample_time(parent)
            if up is not None:
                best = up if best is None else min(best, up)
        self._xform_times[path] = best
        return best

    def _working_space(self) -> str:
        """The stage's colour space: ``colorSpace:name`` in effect on the default prim
        (UsdColorSpaceAPI), else OpenUSD's default, linear Rec.709."""
        prim = self.stage.GetDefaultPrim()
        name = ""
        if prim:
            name = str(Usd.ColorSpaceAPI.ComputeColorSpaceName(prim, self._cs_cache) or "")
        if not name:
            return DEFAULT_COLOR_SPACE
        try:
            space = color_space(name)
        except RadiosityError as exc:
            raise SceneError(f"{prim.GetPath()}: colorSpace:name: {exc}") from None
        if space.is_data:
            self.warn(f"{prim.GetPath()}: colorSpace:name {name!r} is not a colour space; "
                      f"computing in {DEFAULT_COLOR_SPACE}")
            return DEFAULT_COLOR_SPACE
        return name

    def attr_color_space(self, attr: Usd.Attribute) -> str:
        """The colour space an attribute's colours are authored in (its metadata, else inherited)."""
        name = str(Usd.ColorSpaceAPI.ComputeColorSpaceName(attr, self._cs_cache) or "")
        return name or DEFAULT_COLOR_SPACE

    def to_working(self, rgb, attr: Usd.Attribute) -> np.ndarray:
        """Colours read from ``attr`` as linear colours of the working space."""
        rgb = np.asarray(rgb, dtype=np.float64)
        src = self.attr_color_space(attr)
        if src == self.working:
            return rgb
        try:
            return convert_color(rgb, src, self.working)
        except RadiosityError as exc:
            raise SceneError(f"{attr.GetPath()}: {exc}") from None

    @staticmethod
    def _has_default(attr: Usd.Attribute) -> bool:
        """An authored default value (a schema fallback does not count)."""
        return attr.GetResolveInfo(Usd.TimeCode.Default()).GetSource() == Usd.ResolveInfoSourceDefault

    # ------------------------------------------------------------- traversal
    def read(self) -> Scene:
        for err in self.stage.GetCompositionErrors():
            site = getattr(getattr(err, "rootSite", None), "path", None)
            where = f" at {site}" if site is not None else ""
            self.warn(f"composition error{where} (continuing with what composes): {err}")

        mesh_prims, light_prims = self._collect()

        blocks: list[_Block] = []
        meshes: list[MeshInfo] = []
        lights: list[LightInfo] = []
        n_points = 0
        n_faces = 0
        for prim in mesh_prims:
            got = self._read_mesh(prim)
            if got is None:
                continue
            block, info = got
            info.point_start, info.point_stop = n_points, n_points + block.points.shape[0]
            info.face_start, info.face_stop = n_faces, n_faces + block.counts.shape[0]
            n_points, n_faces = info.point_stop, info.face_stop
            meshes.append(info)
            blocks.append(block)
        mesh_blocks = len(blocks)
        for prim, light_type in light_prims:
            block = self._read_light(prim, light_type)
            if block is None:
                continue
            lights.append(LightInfo(str(prim.GetPath()), light_type, n_faces, n_faces + block.counts.shape[0]))
            n_points += block.points.shape[0]
            n_faces += block.counts.shape[0]
            blocks.append(block)
        return self._assemble(blocks, mesh_blocks, meshes, lights)

    def _collect(self) -> tuple[list[Usd.Prim], list[tuple[Usd.Prim, str]]]:
        """Meshes and Rect/Disk lights to read, after visibility, purpose and PointInstancer pruning."""
        invisible = UsdGeom.Tokens.invisible
        pruned_purposes = (UsdGeom.Tokens.guide, UsdGeom.Tokens.proxy)
        predicate = Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)
        prototype_roots: list[Sdf.Path] = []
        meshes: list[Usd.Prim] = []
        lights: list[tuple[Usd.Prim, str]] = []
        it = iter(Usd.PrimRange(self.stage.GetPseudoRoot(), predicate))
        for prim in it:
            if prim.IsPseudoRoot():
                continue
            path = prim.GetPath()
            if prototype_roots and any(path.HasPrefix(r) for r in prototype_roots):
                it.PruneChildren()
                continue
            if self._excluded(prim):
                it.PruneChildren()
                continue
            if prim.IsA(UsdGeom.Imageable):
                img = UsdGeom.Imageable(prim)
                if img.ComputeVisibility(self.tc) == invisible or self._locally_invisible(img):
                    it.PruneChildren()
                    continue
                if img.ComputePurpose() in pruned_purposes:
                    it.PruneChildren()
                    continue
            if prim.IsA(UsdGeom.PointInstancer):
                targets = UsdGeom.PointInstancer(prim).GetPrototypesRel().GetForwardedTargets()
                prototype_roots.extend(targets)
                self.warn(
                    f"{path}: instances of a PointInstancer are not baked "
                    f"(its {len(targets)} prototype(s) and children are skipped)"
                )
                it.PruneChildren()
                continue
            is_mesh = prim.IsA(UsdGeom.Mesh)
            if is_mesh:
                meshes.append(prim)
            if prim.HasAPI(UsdLux.LightAPI):
                light_type = self._classify_light(prim, is_mesh)
                if light_type is not None:
                    lights.append((prim, light_type))
        if prototype_roots:
            # prototypes that live outside (and before) their PointInstancer
            def outside(p: Usd.Prim) -> bool:
                return not any(p.GetPath().HasPrefix(r) for r in prototype_roots)

            meshes = [p for p in meshes if outside(p)]
            lights = [(p, t) for p, t in lights if outside(p)]
        return meshes, lights

    # ------------------------------------------------------------- RadiosityAPI
    def _excluded(self, prim: Usd.Prim) -> bool:
        """``radiosity:exclude`` of the prim's own RadiosityAPI (ancestors are pruned by the traversal)."""
        if not prim.HasAPI(RADIOSITY_API):
            self._check_unapplied(prim)
            return False
        attr = prim.GetAttribute(_API_EXCLUDE)
        value = self.get(attr)
        if value is not None and not isinstance(value, bool):
            raise SchemaError(f"{prim.GetPath()}: {_API_EXCLUDE} must be a bool, got {value!r}")
        return bool(value)

    def _check_unapplied(self, prim: Usd.Prim) -> None:
        names = [
            p.GetName() for p in prim.GetAuthoredPropertiesInNamespace("radiosity")
            if p.GetName() == _API_EXCLUDE or p.GetName() in _API_ATTRS
        ]
        if names:
            self.warn(
                f"{prim.GetPath()}: {', '.join(sorted(names))} authored but RadiosityAPI is not applied; "
                "ignored (apply the schema: prepend apiSchemas = [\"RadiosityAPI\"])"
            )

    def prim_options(self, prim: Usd.Prim) -> _PrimOptions:
        """RadiosityAPI values for ``prim``: per attribute, the nearest authored one on it or its ancestors."""
        path = prim.GetPath()
        cached = self._options.get(path)
        if cached is not None:
            return cached
        parent = prim.GetParent()
        base = self.prim_options(parent) if parent and not parent.IsPseudoRoot() else _PrimOptions()
        own: dict[str, object] = {}
        if prim.HasAPI(RADIOSITY_API):
            for name, key in _API_ATTRS.items():
                attr = prim.GetAttribute(name)
                if attr and attr.HasAuthoredValue():
                    own[key] = self._api_value(prim, name, self.get(attr))
        opts = replace(base, **own) if own else base
        self._options[path] = opts
        return opts

    @staticmethod
    def _api_value(prim: Usd.Prim, name: str, value):
        where = f"{prim.GetPath()}: {name}"
        if name == "radiosity:occluderOnly":
            if not isinstance(value, bool):
                raise SchemaError(f"{where} must be a bool, got {value!r}")
            return value
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise SchemaError(f"{where} must be a number, got {value!r}") from None
        if name == "radiosity:emissionScale":
            if not (math.isfinite(v) and v >= 0):
                raise SchemaError(f"{where} is {v!r}; author a finite factor >= 0")
            return v
        unit = "length in metres" if name == "radiosity:maxEdgeLength" else "area in square metres"
        if not (math.isfinite(v) and v > 0):
            raise SchemaError(f"{where} is {v!r}; author a positive {unit} (or leave it unset)")
        return v

    def _locally_invisible(self, img: UsdGeom.Imageable) -> bool:
        """For ``time=None``: visibility authored only as time samples, at its earliest sample."""
        if self.time is not None:
            return False
        attr = img.GetVisibilityAttr()
        tc = self.time_for(attr)
        return tc != self.tc and attr.Get(tc) == UsdGeom.Tokens.invisible

    def _classify_light(self, prim: Usd.Prim, is_mesh: bool) -> str | None:
        path = prim.GetPath()
        legacy = self._legacy_light_attributes(prim)
        if legacy:
            self.warn(
                f"{path}: light attributes with pre-21.05 names ({', '.join(legacy)}) are not read; "
                "author them as inputs:<name>"
            )
        if prim.IsA(UsdLux.RectLight):
            return "RectLight"
        if prim.IsA(UsdLux.DiskLight):
            return "DiskLight"
        if prim.IsA(UsdLux.SphereLight):
            return "SphereLight"
        if prim.IsA(UsdLux.CylinderLight):
            return "CylinderLight"
        if is_mesh:
            self.warn(
                f"{path}: MeshLightAPI emission is ignored (use an emissiveColor material); "
                "the mesh is read as a surface"
            )
        else:
            kind = prim.GetTypeName() or "untyped light"
            self.warn(f"{path}: {kind} is ignored (only Rect, Disk, Sphere and Cylinder lights become emitters)")
        return None

    @staticmethod
    def _legacy_light_attributes(prim: Usd.Prim) -> list[str]:
        schema = set(prim.GetPrimDefinition().GetPropertyNames())
        out = []
        for attr in prim.GetAuthoredAttributes():
            name = attr.GetName()
            if not name.startswith("inputs:") and f"inputs:{name}" in schema:
                out.append(name)
        return sorted(out)

    # ------------------------------------------------------------- meshes
    def _read_mesh(self, prim: Usd.Prim) -> tuple[_Block, MeshInfo] | None:
        mesh = UsdGeom.Mesh(prim)
        path = str(prim.GetPath())
        pts = self.get_array(mesh.GetPointsAttr(), np.float64, "points")
        fvc = self.get_array(mesh.GetFaceVertexCountsAttr(), np.int64, "faceVertexCounts")
        fvi = self.get_array(mesh.GetFaceVertexIndicesAttr(), np.int64, "faceVertexIndices")
        if pts is None or fvc is None or fvi is None or pts.size == 0 or fvc.size == 0:
            self.warn(f"{path}: mesh has no points or no faces; skipped")
            return None
        if pts.size % 3:
            raise SceneError(f"{path}: points hold {pts.size} numbers, not triples; fix the mesh points")
        local = pts.reshape(-1, 3)
        counts = fvc.ravel()
        indices = fvi.ravel()
        n_pts, n_authored = local.shape[0], counts.shape[0]
        if counts.min() < 0:
            raise SceneError(f"{path}: faceVertexCounts has negative entries; fix the mesh topology")
        if int(counts.sum()) != indices.shape[0]:
            raise SceneError(
                f"{path}: faceVertexCounts sum to {int(counts.sum())} but faceVertexIndices has "
                f"{indices.shape[0]} entries; fix the mesh topology"
            )
        if indices.size and (indices.min() < 0 or indices.max() >= n_pts):
            bad = int(indices[(indices < 0) | (indices >= n_pts)][0])
            raise SceneError(
                f"{path}: faceVertexIndices entry {bad} is out of range for {n_pts} points; fix the mesh topology"
            )
        if not np.all(np.isfinite(local)):
            raise SceneError(f"{path}: points contain NaN or infinite values; fix the mesh points")

        keep = np.ones(n_authored, dtype=bool)
        holes = self.get(mesh.GetHoleIndicesAttr())
        if holes is not None and len(holes):
            h = np.array(holes, dtype=np.int64).ravel()
            bad = (h < 0) | (h >= n_authored)
            if bad.any():
                self.warn(f"{path}: {int(bad.sum())} holeIndices out of range ignored")
            keep[h[~bad]] = False
        small = counts < 3
        if small.any():
            self.warn(f"{path}: {int(small.sum())} face(s) with fewer than 3 vertices skipped")
            keep &= ~small
        if not keep.any():
            self.warn(f"{path}: mesh has no faces left after holes and degenerate faces; skipped")
            return None

        world_from_local = self.world_from_local(prim)
        world = _transform_points(local, world_from_local) * self.mpu
        if not np.all(np.isfinite(world)):
            raise SceneError(f"{path}: the world transform gives NaN or infinite points; fix the transform")
        left = self.get(mesh.GetOrientationAttr()) == UsdGeom.Tokens.leftHanded
        mirrored = bool(np.linalg.det(world_from_local[:3, :3]) < 0.0)
        flip = left != mirrored

        # CSR of the kept faces, reversed when flipping
        offsets_all = np.zeros(n_authored + 1, dtype=np.int64)
        np.cumsum(counts, out=offsets_all[1:])

        def kept_csr(keep):
            kept = np.flatnonzero(keep)
            kc = counts[kept]
            offsets = np.zeros(kept.shape[0] + 1, dtype=np.int64)
            np.cumsum(kc, out=offsets[1:])
            face_of = np.repeat(np.arange(kept.shape[0]), kc)
            corner = np.arange(int(offsets[-1]))
            if flip:
                corner = offsets[face_of] + offsets[face_of + 1] - 1 - corner
            source_corner = offsets_all[kept][face_of] + (corner - offsets[face_of])
            vertices = indices[source_corner]
            triangles, triangle_face = triangulate_faces(world, offsets, vertices)
            return kept, kc, offsets, source_corner, vertices, triangles, triangle_face

        kept, kc, offsets, source_corner, vertices, triangles, triangle_face = kept_csr(keep)
        zero, non_planar, self_int = face_quality(world, offsets, vertices, triangles, triangle_face)
        if non_planar.any():
            self.warn(f"{path}: {int(non_planar.sum())} non-planar face(s) (e.g. face {int(kept[non_planar][0])}) "
                      "split into planar triangles")
        if self_int.any():
            self.warn(f"{path}: {int(self_int.sum())} self-intersecting face(s) (e.g. face "
                      f"{int(kept[self_int][0])}) triangulated as drawn; their overlapping parts count twice")
        if zero.any():
            self.warn(f"{path}: {int(zero.sum())} zero-area face(s) (e.g. face {int(kept[zero][0])}) skipped")
            keep[kept[zero]] = False
            if not keep.any():
                self.warn(f"{path}: mesh has no faces of non-zero area; skipped")
                return None
            kept, kc, offsets, source_corner, vertices, triangles, triangle_face = kept_csr(keep)

        opts = self.prim_options(prim)
        if opts.occluder_only:
            # radiosity:occluderOnly: the faces only occlude, so their materials are not read
            reflectance = np.zeros((n_authored, 3))
            emission = np.zeros((n_authored, 3))
            material_paths: tuple[str, ...] = ()
            face_texture, st_authored = np.full(n_authored, -1, np.int32), None
        else:
            reflectance, emission, material_paths, face_texture, st_authored = self._mesh_materials(
                prim, mesh, counts, indices, n_pts
            )
            emission = emission * opts.emission_scale
        double_sided = bool(self.get(mesh.GetDoubleSidedAttr()))
        scheme = self.get(mesh.GetSubdivisionSchemeAttr())
        info = MeshInfo(
            prim_path=path,
            instance_roots=self._instance_roots(prim),
            point_start=0,
            point_stop=0,
            face_start=0,
            face_stop=0,
            world_from_local=world_from_local,
            double_sided=double_sided,
            flip_winding=flip,
            subdivision_scheme=str(scheme) if scheme is not None else str(UsdGeom.Tokens.catmullClark),
            material_paths=material_paths,
            occluder_only=opts.occluder_only,
        )
        block = _Block(
            points=world,
            local_points=local,
            counts=kc,
            vertices=vertices,
            kind=FACE_KIND_OCCLUDER if opts.occluder_only else FACE_KIND_SURFACE,
            source_index=kept,
            reflectance=reflectance[kept],
            emission=emission[kept],
            double_sided=np.full(kept.shape[0], double_sided),
            triangles=triangles,
            triangle_face=triangle_face,
            max_edge=opts.max_edge,
            min_area=opts.min_area,
            texture=face_texture[kept],
            corner_st=None if st_authored is None else st_authored[source_corner],
        )
        return block, info

    @staticmethod
    def _instance_roots(prim: Usd.Prim) -> tuple[str, ...]:
        if not prim.IsInstanceProxy():
            return ()
        roots = []
        q = prim.GetParent()
        while q and not q.IsPseudoRoot():
            if q.IsInstance():
                roots.append(str(q.GetPath()))
            q = q.GetParent()
        return tuple(reversed(roots))

    # ------------------------------------------------------------- materials
    def _bound_material(self, prim: Usd.Prim) -> UsdShade.Material | None:
        api = UsdShade.MaterialBindingAPI(prim)
        for purpose in (UsdShade.Tokens.full, UsdShade.Tokens.preview):
            material, _ = api.ComputeBoundMaterial(purpose)
            if material:
                return material
        return None

    def _mesh_materials(
        self, prim: Usd.Prim, mesh: UsdGeom.Mesh, counts: np.ndarray, indices: np.ndarray, n_pts: int
    ) -> tuple[np.ndarray, np.ndarray, tuple[str, ...], np.ndarray, np.ndarray | None]:
        """Per authored face: reflectance (F, 3), emission (F, 3), the bound material
        paths, the texture (F,) int32 (-1 none) and per authored corner the texture
        coordinates (C, 2) (None when no face is textured)."""
        path = str(prim.GetPath())
        F = counts.shape[0]
        materials: list[UsdShade.Material] = []
        slot_of: dict[str, int] = {}
        assign = np.full(F, -1, dtype=np.int64)

        def slot(material: UsdShade.Material | None) -> int:
            if material is None:
                return -1
            key = str(material.GetPath())
            if key not in slot_of:
                slot_of[key] = len(materials)
                materials.append(material)
            return slot_of[key]

        assign[:] = slot(self._bound_material(prim))
        for subset in UsdShade.MaterialBindingAPI(prim).GetMaterialBindSubsets():
            sub_path = subset.GetPath()
            element = self.get(subset.GetElementTypeAttr())
            if element is not None and element != UsdGeom.Tokens.face:
                self.warn(f"{sub_path}: materialBind GeomSubset of element type {element!r} ignored")
                continue
            ids = self.get(subset.GetIndicesAttr())
            ids = np.array(ids if ids is not None else [], dtype=np.int64).ravel()
            bad = (ids < 0) | (ids >= F)
            if bad.any():
                self.warn(f"{sub_path}: {int(bad.sum())} GeomSubset indices out of range for {F} faces ignored")
                ids = ids[~bad]
            # an unbound subset inherits the mesh's binding through ComputeBoundMaterial
            assign[ids] = slot(self._bound_material(subset.GetPrim()))

        reflectance = np.empty((F, 3), dtype=np.float64)
        emission = np.zeros((F, 3), dtype=np.float64)
        face_texture = np.full(F, -1, dtype=np.int32)
        corner_st: np.ndarray | None = None
        unresolved = assign < 0
        primvar_cache: dict[str, np.ndarray | None] = {}

        def primvar_faces(name: str) -> np.ndarray | None:
            if name not in primvar_cache:
                primvar_cache[name] = self._primvar_per_face(prim, name, counts, indices, n_pts)
            return primvar_cache[name]

        for s, material in enumerate(materials):
            faces = assign == s
            if not faces.any():
                continue
            surface = self._surface(material)
            if surface is None:
                unresolved |= faces
                continue
            label = f"material {material.GetPath()}"
            diffuse = np.broadcast_to(surface.diffuse, (int(faces.sum()), 3))
            if surface.diffuse_primvar is not None:
                from_primvar = primvar_faces(surface.diffuse_primvar)
                if from_primvar is not None:
                    diffuse = from_primvar[faces]
                    label = f"material {material.GetPath()} (primvars:{surface.diffuse_primvar})"
            reflectance[faces] = self._check_reflectance(diffuse, path, label)
            emission[faces] = self._check_emission(surface.emission, path, label)
            if surface.diffuse_texture is not None:
                tex = self.textures[surface.diffuse_texture]
                st = self._primvar_per_corner(prim, tex.primvar, counts, indices, n_pts)
                if st is None:
                    self.warn(
                        f"{path}: texture {tex.path} ({tex.label}) reads primvars:{tex.primvar}, which the mesh "
                        "does not have (or cannot be used); its faces take the texture's mean colour"
                    )
                else:
                    if corner_st is None:
                        corner_st = np.full((indices.shape[0], 2), np.nan)
                    corner_faces = np.repeat(faces, counts)
                    corner_st[corner_faces] = st[corner_faces]
                    face_texture[faces] = surface.diffuse_texture

        if unresolved.any():
            display = primvar_faces("displayColor")
            if display is not None:
                reflectance[unresolved] = self._check_reflectance(display[unresolved], path, "primvars:displayColor")
            else:
                reflectance[unresolved] = DEFAULT_REFLECTANCE
        return reflectance, emission, tuple(str(m.GetPath()) for m in materials), face_texture, corner_st

    def _check_reflectance(self, rho: np.ndarray, prim_path: str, source: str) -> np.ndarray:
        rho = np.asarray(rho, dtype=np.float64)
        if not np.all(np.isfinite(rho)):
            raise SceneError(f"{prim_path}: reflectance from {source} is NaN or infinite; fix the colour")
        high, low = rho >= 1.0, rho < 0.0
        if not (high.any() or low.any()):
            return rho
        worst = float(rho.max()) if high.any() else float(rho.min())
        if not self.clamp:
            what = ">= 1 (a surface cannot reflect all light)" if high.any() else "negative"
            raise SceneError(
                f"{prim_path}: reflectance from {source} is {what} (e.g. {worst:g}); "
                "lower it below 1 or pass clamp_reflectance"
            )
        self.warn(
            f"{prim_path}: reflectance from {source} outside [0, 1) (e.g. {worst:g}) "
            f"clamped to [0, {MAX_CLAMPED_REFLECTANCE}]"
        )
        return np.clip(rho, 0.0, MAX_CLAMPED_REFLECTANCE)

    @staticmethod
    def _check_emission(le: np.ndarray, prim_path: str, source: str) -> np.ndarray:
        le = np.asarray(le, dtype=np.float64)
        if not np.all(np.isfinite(le)) or np.any(le < 0):
            raise SceneError(
                f"{prim_path}: emissiveColor from {source} is {le.tolist()}; emission must be finite and non-negative"
            )
        return le

    def _surface(self, material: UsdShade.Material) -> _Surface | None:
        """UsdPreviewSurface values of a material (cached); None means treat the faces as unbound."""
        key = str(material.GetPath())
        if key in self._surfaces:
            return self._surfaces[key]
        shader, _, _ = material.ComputeSurfaceSource()
        surface = None
        if not shader:
            self.warn(
                f"material {key}: no universal surface shader ({self._other_surfaces(material)}); "
                "faces bound to it use displayColor or the default reflectance"
            )
        elif shader.GetShaderId() != "UsdPreviewSurface":
            self.warn(
                f"material {key}: surface shader {shader.GetPath()} is {self._describe_shader(shader)}, "
                "not UsdPreviewSurface; faces bound to it use displayColor or the default reflectance"
            )
        else:
            notes: list[str] = []
            diffuse, primvar, texture = self._preview_input(shader, "diffuseColor", notes, key)
            emission, _, _ = self._preview_input(shader, "emissiveColor", notes, key, textures=False)
            if notes:
                self.warn(f"material {key}: {'; '.join(notes)}")
            if texture is not None:
                diffuse = self.textures[texture].mean()
            surface = _Surface(diffuse=diffuse, emission=emission, diffuse_primvar=primvar, diffuse_texture=texture)
        self._surfaces[key] = surface
        return surface

    @staticmethod
    def _describe_shader(shader: UsdShade.Shader) -> str:
        sid = shader.GetShaderId()
        if sid:
            return f"id {sid}"
        for ctx in ("glslfx", "mtlx", "osl", ""):
            asset = shader.GetSourceAsset(ctx)
            if asset and asset.path:
                return f"source asset {asset.path}"
        return "a shader without info:id"

    def _other_surfaces(self, material: UsdShade.Material) -> str:
        found = []
        for output in material.GetSurfaceOutputs():
            for info in output.GetConnectedSources()[0] if output.HasConnectedSource() else ():
                ctx = output.GetBaseName().rpartition(":")[0] or "universal"
                found.append(f"{ctx}: {self._describe_shader(UsdShade.Shader(info.source.GetPrim()))}")
        return "found " + ", ".join(found) if found else "none connected"

    def _preview_input(
        self, shader: UsdShade.Shader, name: str, notes: list[str], material: str = "", *, textures: bool = True
    ) -> tuple[np.ndarray, str | None, int | None]:
        """Value of a UsdPreviewSurface colour input, following connections, as a
        linear colour of the working space.

        Returns (rgb, primvar, texture): ``primvar`` names the primvar a
        UsdPrimvarReader feeding the input reads (the caller uses it when the
        mesh has it); ``texture`` indexes ``self.textures`` when a readable
        UsdUVTexture feeds it (``rgb`` is then the texture's fallback value).
        """
        default = np.array(PREVIEW_SURFACE_DEFAULTS[name], dtype=np.float64)
        inp = shader.GetInput(name)
        if not inp:
            return default, None, None
        own_raw = _as_rgb(self.get(inp.GetAttr()))
        own = None if own_raw is None else self.to_working(own_raw, inp.GetAttr())
        for attr in inp.GetValueProducingAttributes():
            if UsdShade.Input.IsInput(attr):
                value = _as_rgb(self.get(attr))
                if value is not None:
                    return self.to_working(value, attr), None, None
                continue
            node = UsdShade.Shader(attr.GetPrim())
            node_id = node.GetShaderId() or ""
            fallback_input = node.GetInput("fallback")
            fallback = _as_rgb(self.get(fallback_input.GetAttr())) if fallback_input else None
            if fallback is not None and not fallback_input.GetAttr().HasAuthoredValue():
                fallback = None
            if fallback is not None:
                fallback = self.to_working(fallback, fallback_input.GetAttr())
            if node_id.startswith(_PRIMVAR_READER_PREFIX):
                varname_input = node.GetInput("varname")
                varname = self.get(varname_input.GetAttr()) if varname_input else None
                value = fallback if fallback is not None else own if own is not None else default
                return value, (str(varname) if varname else None), None
            if fallback is not None:
                value, used = fallback, "its inputs:fallback"
            elif own is not None:
                value, used = own, f"the authored inputs:{name}"
            else:
                value, used = default, "the UsdPreviewSurface default"
            if node_id == "UsdUVTexture" and textures:
                channel = attr.GetBaseName()
                texture, reason = self._uv_texture(node, channel, material)
                if texture is not None:
                    if isinstance(texture, np.ndarray):  # st not connected: one colour
                        return texture, None, None
                    return value, None, texture
                notes.append(f"inputs:{name}: texture {reason}; using {used} {value.tolist()}")
                return value, None, None
            kind = f"texture {node.GetPath()}" if "Texture" in node_id else f"shader {node.GetPath()}"
            notes.append(
                f"inputs:{name} is connected to {kind} ({node_id or self._describe_shader(node)}), "
                f"which is not evaluated; using {used} {value.tolist()}"
            )
            return value, None, None
        return (own if own is not None else default), None, None

    def _uv_texture(self, node: UsdShade.Shader, channel: str, material: str):
        """Read the UsdUVTexture ``node`` feeding a colour through output ``channel``.

        Returns (texture, reason): ``texture`` is an index into ``self.textures``,
        or an (3,) colour when its ``st`` is a constant, or None with ``reason``
        saying (with the file name) why it could not be used.
        """
        from .textures import TextureReadError, load_texture

        def val(input_name, fallback):
            i = node.GetInput(input_name)
            if not i:
                return fallback
            v = self.get(i.GetAttr())
            return fallback if v is None else v

        file_input = node.GetInput("file")
        asset = self.get(file_input.GetAttr()) if file_input else None
        if asset is None or not getattr(asset, "path", ""):
            return None, f"{node.GetPath()} has no inputs:file"
        resolved = asset.resolvedPath or ""
        shown = asset.path
        file_space = None
        if file_input.GetAttr().HasColorSpace():
            file_space = str(file_input.GetAttr().GetColorSpace()) or None
        st_primvar, transform, constant_st = self._st_source(node)
        channel = channel if channel in ("rgb", "r", "g", "b", "a") else "rgb"
        key = (resolved or shown, str(val("sourceColorSpace", "auto")), file_space, channel,
               tuple(np.asarray(val("scale", (1, 1, 1, 1)), float).ravel()),
               tuple(np.asarray(val("bias", (0, 0, 0, 0)), float).ravel()),
               str(val("wrapS", "useMetadata")), str(val("wrapT", "useMetadata")),
               st_primvar, None if transform is None else tuple(transform.ravel()))
        if resolved:
            self._read_file(resolved)
        if key not in self._texture_keys:
            index = None
            if not resolved:
                reason = f"file {shown} ({node.GetPath()}) not found"
            else:
                try:
                    tex = load_texture(
                        resolved,
                        label=str(node.GetPath()),
                        source_color_space=str(val("sourceColorSpace", "auto")),
                        file_space_override=file_space,
                        working_space=self.working,
                        scale=np.asarray(val("scale", (1, 1, 1, 1)), float).ravel(),
                        bias=np.asarray(val("bias", (0, 0, 0, 0)), float).ravel(),
                        channels=channel,
                        wrap_s=str(val("wrapS", "useMetadata")),
                        wrap_t=str(val("wrapT", "useMetadata")),
                        st_transform=transform,
                        primvar=st_primvar or "st",
                    )
                except TextureReadError as exc:
                    reason = f"file {shown} ({node.GetPath()}) cannot be read: {exc}"
                except RadiosityError as exc:
                    reason = f"file {shown} ({node.GetPath()}): {exc}"
                else:
                    tex.image = self._check_reflectance(
                        tex.image.reshape(-1, 3), material or str(node.GetPath()), f"texture {shown}"
                    ).reshape(tex.image.shape)
                    index = len(self.textures)
                    self.textures.append(tex)
                    reason = ""
            self._texture_keys[key] = (index, reason)
        index, reason = self._texture_keys[key]
        if index is None:
            return None, reason
        if constant_st is not None:
            from ..kernels.surface import sample_bilinear

            tex = self.textures[index]
            st = (tex.st_transform @ np.r_[constant_st, 1.0])[:2].reshape(1, 2)
            out = np.empty((1, 3))
            sample_bilinear(tex.image, np.ascontiguousarray(st), tex.wrap_s, tex.wrap_t, out)
            return out[0], ""
        return index, ""

    def _st_source(self, node: UsdShade.Shader):
        """(primvar name, 3x3 transform or None, constant st or None) of a UsdUVTexture's ``st``."""
        return self._st_from_input(node.GetInput("st"))

    def _st_from_input(self, st_input):
        """Follow a float2 texture-coordinate input through UsdTransform2d nodes to a
        UsdPrimvarReader (its primvar) or to a constant value."""
        if not st_input:
            return None, None, np.zeros(2)
        for attr in st_input.GetValueProducingAttributes():
            if UsdShade.Input.IsInput(attr):
                v = self.get(attr)
                return None, None, np.asarray(v if v is not None else (0.0, 0.0), float).ravel()[:2]
            src = UsdShade.Shader(attr.GetPrim())
            sid = src.GetShaderId() or ""
            if sid == "UsdTransform2d":
                def v2(n, d):
                    i = src.GetInput(n)
                    x = self.get(i.GetAttr()) if i else None
                    return np.asarray(d if x is None else x, float).ravel()
                sc, tr = v2("scale", (1.0, 1.0)), v2("translation", (0.0, 0.0))
                rot = math.radians(float(v2("rotation", (0.0,))[0]))
                c, s_ = math.cos(rot), math.sin(rot)
                # UsdTransform2d: scale, then rotate (degrees, counter-clockwise), then translate
                m = np.array([[c * sc[0], -s_ * sc[1], tr[0]], [s_ * sc[0], c * sc[1], tr[1]], [0.0, 0.0, 1.0]])
                name, inner, constant = self._st_from_input(src.GetInput("in"))
                if constant is not None:
                    return None, None, (m @ np.r_[constant, 1.0])[:2]
                return name, (m if inner is None else m @ inner), None
            if sid.startswith(_PRIMVAR_READER_PREFIX):
                vi = src.GetInput("varname")
                v = self.get(vi.GetAttr()) if vi else None
                return (str(v) if v else "st"), None, None
            break
        v = self.get(st_input.GetAttr())
        return None, None, np.asarray(v if v is not None else (0.0, 0.0), float).ravel()[:2]

    def _primvar_per_corner(
        self, prim: Usd.Prim, name: str, counts: np.ndarray, indices: np.ndarray, n_pts: int, width: int = 2,
        colour: bool = False,
    ) -> np.ndarray | None:
        """Values (C, width) of a primvar at every authored face corner, any
        interpolation; None if the mesh lacks it or it is unusable (warned)."""
        got = self._flat_primvar(prim, name, width, colour)
        if got is None:
            return None
        v, interp = got
        path = prim.GetPath()
        F = counts.shape[0]
        if interp == UsdGeom.Tokens.constant:
            return np.repeat(v[:1], indices.shape[0], axis=0)
        if interp == UsdGeom.Tokens.uniform:
            if v.shape[0] != F:
                self.warn(f"{path}: uniform primvars:{name} has {v.shape[0]} values for {F} faces; ignored")
                return None
            return np.repeat(v, counts, axis=0)
        if interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying):
            if v.shape[0] != n_pts:
                self.warn(f"{path}: {interp} primvars:{name} has {v.shape[0]} values for {n_pts} points; ignored")
                return None
            return v[indices]
        if interp == UsdGeom.Tokens.faceVarying:
            if v.shape[0] != indices.shape[0]:
                self.warn(
                    f"{path}: faceVarying primvars:{name} has {v.shape[0]} values for {indices.shape[0]} "
                    "face corners; ignored"
                )
                return None
            return v
        self.warn(f"{path}: primvars:{name} has unknown interpolation {interp!r}; ignored")
        return None

    def _flat_primvar(self, prim: Usd.Prim, name: str, width: int, colour: bool = False):
        """(values (n, width) float64, interpolation) of a primvar, flattened (colours
        converted to the working space); None if unusable."""
        pv = UsdGeom.PrimvarsAPI(prim).GetPrimvar(name)
        if not pv or not pv.HasValue():
            return None
        path = prim.GetPath()
        values = pv.ComputeFlattened(self.time_for(pv.GetAttr()))
        if values is None:
            self.warn(f"{path}: primvars:{name} cannot be flattened (bad indices?); ignored")
            return None
        if len(values) == 0:
            return None
        try:
            v = np.array(values, dtype=np.float64)
        except (TypeError, ValueError):
            self.warn(f"{path}: primvars:{name} is not numeric; ignored")
            return None
        if v.ndim == 1:
            v = np.repeat(v[:, None], width, axis=1) if pv.GetElementSize() == 1 else v.reshape(-1, pv.GetElementSize())
        if v.ndim != 2 or v.shape[1] < width:
            self.warn(f"{path}: primvars:{name} does not hold {width}-component values; ignored")
            return None
        v = v[:, :width]
        if colour:
            v = self.to_working(v, pv.GetAttr())
        return v, pv.GetInterpolation()

    def _primvar_per_face(
        self, prim: Usd.Prim, name: str, counts: np.ndarray, indices: np.ndarray, n_pts: int
    ) -> np.ndarray | None:
        """Per authored face mean (F, 3) of a colour primvar, any interpolation; None if unusable."""
        pv = UsdGeom.PrimvarsAPI(prim).GetPrimvar(name)
        if pv and pv.HasValue() and pv.GetInterpolation() == UsdGeom.Tokens.uniform:
            got = self._flat_primvar(prim, name, 3, colour=True)
            if got is None:
                return None
            if got[0].shape[0] != counts.shape[0]:
                self.warn(f"{prim.GetPath()}: uniform primvars:{name} has {got[0].shape[0]} values for "
                          f"{counts.shape[0]} faces; ignored")
                return None
            return got[0]
        corner_values = self._primvar_per_corner(prim, name, counts, indices, n_pts, width=3, colour=True)
        if corner_values is None:
            return None
        csum = np.zeros((corner_values.shape[0] + 1, 3))
        np.cumsum(corner_values, axis=0, out=csum[1:])
        ends = np.cumsum(counts)
        sums = csum[ends] - csum[ends - counts]
        return sums / np.maximum(counts, 1)[:, None]

    # ------------------------------------------------------------- lights
    def _read_light(self, prim: Usd.Prim, light_type: str) -> _Block | None:
        path = prim.GetPath()
        if light_type == "RectLight":
            lux = UsdLux.RectLight(prim)
            w = self._light_size(prim, "width", lux.GetWidthAttr())
            h = self._light_size(prim, "height", lux.GetHeightAttr())
            # corners in the local XY plane, ordered so the right-hand normal is local -Z
            local = np.array(
                [[-w / 2, -h / 2, 0.0], [-w / 2, h / 2, 0.0], [w / 2, h / 2, 0.0], [w / 2, -h / 2, 0.0]]
            )
        elif light_type == "DiskLight":
            lux = UsdLux.DiskLight(prim)
            r = self._light_size(prim, "radius", lux.GetRadiusAttr())
            n = self.disk_segments
            # regular n-gon with the disk's area: (n/2) R^2 sin(2 pi/n) = pi r^2; clockwise seen from +Z
            R = r * math.sqrt(2.0 * math.pi / (n * math.sin(2.0 * math.pi / n)))
            angle = -2.0 * math.pi * np.arange(n) / n
            local = np.stack([R * np.cos(angle), R * np.sin(angle), np.zeros(n)], axis=1)
        elif light_type == "SphereLight":
            lux = UsdLux.SphereLight(prim)
            r = self._light_size(prim, "radius", lux.GetRadiusAttr())
            local, faces = _tessellated_sphere(r, self.disk_segments)
        else:
            lux = UsdLux.CylinderLight(prim)
            r = self._light_size(prim, "radius", lux.GetRadiusAttr())
            length = self._light_size(prim, "length", lux.GetLengthAttr())
            local, faces = _tessellated_cylinder(r, length, self.disk_segments)
        if light_type in ("RectLight", "DiskLight"):
            faces = [list(range(local.shape[0]))]
        if prim.HasAPI(UsdLux.ShapingAPI):
            self.warn(f"{path}: ShapingAPI (cone, focus, IES) is ignored; the light is read as Lambertian")
        texture_colour = None
        if light_type == "RectLight":
            tex = self.get(lux.GetTextureFileAttr())
            if tex is not None and tex.path:
                texture_colour = self._light_texture_colour(path, lux.GetTextureFileAttr(), tex)

        world_from_local = self.world_from_local(prim)
        if np.linalg.det(world_from_local[:3, :3]) < 0.0:
            faces = [f[::-1] for f in faces]  # a mirror flips the right-hand normal; restore "front = emitting side"
        world = _transform_points(local, world_from_local) * self.mpu
        area = (sum(polygon_area(world[f]) for f in faces) if np.all(np.isfinite(world)) else float("nan"))
        if not (area > 0.0 and math.isfinite(area)):
            self.warn(f"{path}: {light_type} has zero or undefined area ({area:g} m^2); skipped")
            return None

        intensity = float(self.get(lux.GetIntensityAttr()))
        exposure = float(self.get(lux.GetExposureAttr()))
        colour = self.to_working(_as_rgb(self.get(lux.GetColorAttr())), lux.GetColorAttr())
        radiance = intensity * 2.0**exposure * colour
        if texture_colour is not None:
            radiance = radiance * texture_colour
        if bool(self.get(lux.GetEnableColorTemperatureAttr())):
            kelvin = float(self.get(lux.GetColorTemperatureAttr()))
            try:
                radiance = radiance * blackbody_rgb(kelvin, self.working)
            except RadiosityError as exc:
                raise SceneError(f"{path}: inputs:colorTemperature {kelvin!r}: {exc}") from None
        if bool(self.get(lux.GetNormalizeAttr())):
            radiance = radiance / area
        opts = self.prim_options(prim)
        radiance = radiance * opts.emission_scale
        if opts.occluder_only:
            self.warn(f"{path}: radiosity:occluderOnly does not apply to a light (lights never occlude); ignored")
        if not np.all(np.isfinite(radiance)) or np.any(radiance < 0):
            raise SceneError(
                f"{path}: {light_type} radiance {radiance.tolist()} is negative or not finite; "
                "check inputs:intensity, exposure and color"
            )
        nf = len(faces)
        tris = [np.stack([np.full(len(f) - 2, f[0]), f[1:-1], f[2:]], axis=1) for f in map(np.asarray, faces)]
        return _Block(
            points=world,
            local_points=local,
            counts=np.array([len(f) for f in faces], dtype=np.int64),
            vertices=np.concatenate([np.asarray(f, dtype=np.int64) for f in faces]),
            kind=FACE_KIND_LIGHT,
            source_index=np.arange(nf, dtype=np.int64),
            reflectance=np.zeros((nf, 3)),
            emission=np.tile(radiance.reshape(1, 3), (nf, 1)),
            double_sided=np.zeros(nf, dtype=bool),
            triangles=np.concatenate(tris).astype(np.int64),
            triangle_face=np.repeat(np.arange(nf), [len(f) - 2 for f in faces]).astype(np.int64),
            max_edge=opts.max_edge,
            min_area=opts.min_area,
        )

    def _light_texture_colour(self, path, attr: Usd.Attribute, asset) -> np.ndarray | None:
        """Mean linear colour of a RectLight's ``inputs:texture:file`` (the light's
        emission is uniform over its area, so a texture contributes its average)."""
        from .textures import TextureReadError, load_texture

        resolved = asset.resolvedPath or ""
        space = str(attr.GetColorSpace()) if attr.HasColorSpace() else None
        if resolved:
            self._read_file(resolved)
            try:
                tex = load_texture(resolved, label=str(path), file_space_override=space, working_space=self.working)
            except (TextureReadError, RadiosityError) as exc:
                reason = f"cannot be read: {exc}"
            else:
                return tex.mean()
        else:
            reason = "not found"
        self.warn(f"{path}: inputs:texture:file {asset.path} {reason}; the light is read with its uniform colour")
        return None

    def _light_size(self, prim: Usd.Prim, name: str, attr: Usd.Attribute) -> float:
        value = float(self.get(attr))
        if value < 0:
            # a negative size would mirror the polygon and turn its emitting side around
            self.warn(f"{prim.GetPath()}: inputs:{name} is negative ({value:g}); its absolute value is used")
        return abs(value)

    # ------------------------------------------------------------- assembly
    def _assemble(
        self, blocks: list[_Block], mesh_blocks: int, meshes: list[MeshInfo], lights: list[LightInfo]
    ) -> Scene:
        def cat(arrays, dtype, shape_tail=()):
            if not arrays:
                return np.zeros((0,) + shape_tail, dtype=dtype)
            return np.ascontiguousarray(np.concatenate(arrays), dtype=dtype)

        n_pts = np.cumsum([0] + [b.points.shape[0] for b in blocks])
        n_faces = np.cumsum([0] + [b.counts.shape[0] for b in blocks])
        counts = cat([b.counts for b in blocks], np.int64)
        if counts.sum() >= np.iinfo(np.int32).max or n_pts[-1] >= np.iinfo(np.int32).max:
            raise SceneError(f"{self.stage.GetRootLayer().identifier}: scene too large for int32 indices")
        offsets = np.zeros(counts.shape[0] + 1, dtype=np.int32)
        np.cumsum(counts, out=offsets[1:])
        face_mesh = [np.full(b.counts.shape[0], i if i < mesh_blocks else -1) for i, b in enumerate(blocks)]
        face_light = [
            np.full(b.counts.shape[0], i - mesh_blocks if i >= mesh_blocks else -1) for i, b in enumerate(blocks)
        ]
        scene = Scene(
            meters_per_unit=self.mpu,
            up_axis=self.up_axis,
            time_code=self.time,
            root_layer=str(self.stage.GetRootLayer().identifier),
            points=cat([b.points for b in blocks], np.float64, (3,)),
            local_points=cat([b.local_points for b in blocks], np.float64, (3,)),
            face_offsets=offsets,
            face_vertices=cat([b.vertices + n_pts[i] for i, b in enumerate(blocks)], np.int32),
            face_kind=cat([np.full(b.counts.shape[0], b.kind) for b in blocks], np.int8),
            face_mesh=cat(face_mesh, np.int32),
            face_light=cat(face_light, np.int32),
            face_source_index=cat([b.source_index for b in blocks], np.int32),
            face_reflectance=cat([b.reflectance for b in blocks], np.float64, (3,)),
            face_emission=cat([b.emission for b in blocks], np.float64, (3,)),
            face_double_sided=cat([b.double_sided for b in blocks], np.bool_),
            triangles=cat([b.triangles + n_pts[i] for i, b in enumerate(blocks)], np.int32, (3,)),
            triangle_face=cat([b.triangle_face + n_faces[i] for i, b in enumerate(blocks)], np.int32),
            face_max_edge=cat([np.full(b.counts.shape[0], b.max_edge) for b in blocks], np.float64),
            face_min_area=cat([np.full(b.counts.shape[0], b.min_area) for b in blocks], np.float64),
            face_texture=cat([np.full(b.counts.shape[0], -1) if b.texture is None else b.texture for b in blocks],
                             np.int32),
            corner_st=cat([np.full((b.vertices.shape[0], 2), np.nan) if b.corner_st is None else b.corner_st
                           for b in blocks], np.float64, (2,)),
            textures=list(self.textures),
            source_files=list(self.source_files),
            color_space=self.working,
            meshes=meshes,
            lights=lights,
            warnings=self.warnings,
        )
        scene.validate()
        return scene


def _tessellated_sphere(r: float, segments: int):
    """A UV sphere (``segments // 2`` around, half as many rings: 128 faces for the
    default 32) whose faces' outward right-hand normals point away from the centre,
    scaled so its area, hence its emitted power, is the sphere's 4 pi r^2.  Seen from
    a point, its projected solid angle is then within about 1 % of the sphere's
    (1.1 % short at 7.5 radii for 128 faces: tests/test_bake.py)."""
    n_lon = max(segments // 2, 8)
    n_lat = max(n_lon // 2, 4)
    pts = [(0.0, 0.0, 1.0)]
    for i in range(1, n_lat):
        th = math.pi * i / n_lat
        for j in range(n_lon):
            ph = 2.0 * math.pi * j / n_lon
            pts.append((math.sin(th) * math.cos(ph), math.sin(th) * math.sin(ph), math.cos(th)))
    pts.append((0.0, 0.0, -1.0))
    pts = np.array(pts)
    ring = lambda i, j: 1 + (i - 1) * n_lon + (j % n_lon)  # noqa: E731
    faces = [[0, ring(1, j), ring(1, j + 1)] for j in range(n_lon)]
    for i in range(1, n_lat - 1):
        faces += [[ring(i, j), ring(i + 1, j), ring(i + 1, j + 1), ring(i, j + 1)] for j in range(n_lon)]
    last = len(pts) - 1
    faces += [[ring(n_lat - 1, j), last, ring(n_lat - 1, j + 1)] for j in range(n_lon)]
    unit_area = sum(polygon_area(pts[f]) for f in faces)
    return pts * (r * math.sqrt(4.0 * math.pi / unit_area)), faces


def _tessellated_cylinder(r: float, length: float, segments: int):
    """The side of a cylinder along local X (UsdLux: no light from the end caps), as
    ``segments`` outward-facing quads whose area equals 2 pi r length."""
    n = max(segments, 8)
    # a regular n-gon prism side has perimeter 2 n sin(pi/n) R; match 2 pi r
    R = r * math.pi / (n * math.sin(math.pi / n))
    ang = 2.0 * math.pi * np.arange(n) / n
    ring = np.stack([np.cos(ang) * R, np.sin(ang) * R], axis=1)
    pts = np.concatenate([np.c_[np.full(n, -length / 2), ring], np.c_[np.full(n, length / 2), ring]])
    faces = [[j, (j + 1) % n, n + (j + 1) % n, n + j] for j in range(n)]
    return pts, faces
