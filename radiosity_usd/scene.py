"""The Scene: everything the solver needs from a USD stage, as plain numpy arrays.

All lengths are metres in world space (authored values times the stage's
``metersPerUnit``, after the full world transform).  Colours are linear RGB in
the stage's colour space (linear Rec.709 unless said otherwise).

Conventions (see DESIGN.md):

* points are ``(n, 3) float64`` C-contiguous arrays;
* indices are ``int32`` with ``-1`` meaning "none";
* polygons are in CSR form: ``face_offsets`` (``F + 1``) and ``face_vertices``;
* every face is wound so that its right-hand-rule normal in *world* space is the
  geometric front (the reader reverses faces of ``leftHanded`` meshes and of
  meshes under a mirroring transform, and records that in ``MeshInfo.flip_winding``);
* ``face_emission`` is emitted radiance ``L_e`` (W sr^-1 m^-2), Lambertian;
  the radiosity of an emitter is ``E = pi * L_e`` (W m^-2);
* ``face_reflectance`` is the diffuse reflectance rho in ``[0, 1)``;
* ``face_kind`` says what a face does (``FACE_KIND_*``): a surface occludes,
  receives, reflects and may emit; a light only emits; an occluder (a mesh under
  ``radiosity:occluderOnly``) only occludes, with zero reflectance and emission;
* ``face_max_edge`` / ``face_min_area`` are per-face overrides of the element
  size (metres / square metres, from ``RadiosityAPI``), NaN where not authored.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import SceneError

#: a mesh face: occludes, receives, reflects, and emits when its emission > 0
#: luminance weights of linear Rec.709 (the default working space): scalar power, ranking,
#: exposure and error measures everywhere use these
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])

FACE_KIND_SURFACE = 0
#: a face from a UsdLux light: emits only (neither receives nor occludes)
FACE_KIND_LIGHT = 1
#: a face of a ``radiosity:occluderOnly`` mesh: occludes only (neither receives,
#: reflects nor emits; not baked)
FACE_KIND_OCCLUDER = 2
FACE_KINDS = (FACE_KIND_SURFACE, FACE_KIND_LIGHT, FACE_KIND_OCCLUDER)

#: reflectance used when a mesh has neither a bound material nor displayColor
DEFAULT_REFLECTANCE = (0.5, 0.5, 0.5)


@dataclass
class MeshInfo:
    """One baked ``UsdGeom.Mesh`` occurrence on the stage."""

    prim_path: str
    """Path of the mesh prim on the composed stage (an instance-proxy path when it
    lies inside an instance)."""
    instance_roots: tuple[str, ...]
    """Paths of the instanceable prims above it, outermost first; the writer makes
    them non-instanceable so the per-occurrence bake can be authored.  Empty when
    the mesh is not inside an instance."""
    point_start: int
    point_stop: int
    """Range of this mesh's points in ``Scene.points`` / ``Scene.local_points``.
    Point ``Scene.point_start + k`` is the mesh's authored point ``k``."""
    face_start: int
    face_stop: int
    """Range of this mesh's (non-hole) faces in the Scene's face arrays."""
    world_from_local: np.ndarray
    """(4, 4) float64, USD row-vector convention (``p_world = [p, 1] @ M``), in stage
    units (metres are ``meters_per_unit`` times these)."""
    double_sided: bool
    flip_winding: bool
    """True when the reader reversed the authored vertex order of every face
    (``orientation = leftHanded`` XOR a mirroring world transform)."""
    subdivision_scheme: str
    """The authored (or fallback) ``subdivisionScheme``; baking uses the control cage."""
    material_paths: tuple[str, ...] = ()
    """Distinct bound materials (paths), for reporting."""
    occluder_only: bool = False
    """True for a ``radiosity:occluderOnly`` mesh: its faces are ``FACE_KIND_OCCLUDER``
    and it is not baked (no elements, nothing written)."""


@dataclass
class LightInfo:
    """A UsdLux light turned into emitting polygons."""

    prim_path: str
    light_type: str  # "RectLight" or "DiskLight"
    face_start: int
    face_stop: int


@dataclass
class Scene:
    meters_per_unit: float
    up_axis: str
    time_code: float | None
    """The time code the stage was read at; ``None`` means ``Usd.TimeCode.Default()``."""
    root_layer: str
    """Identifier (path) of the stage's root layer."""

    points: np.ndarray  # (P, 3) float64, world metres
    local_points: np.ndarray  # (P, 3) float64, authored local points (stage units)

    face_offsets: np.ndarray  # (F + 1,) int32
    face_vertices: np.ndarray  # (face_offsets[-1],) int32 into points
    face_kind: np.ndarray  # (F,) int8, FACE_KIND_*
    face_mesh: np.ndarray  # (F,) int32 index into meshes, -1 for lights
    face_light: np.ndarray  # (F,) int32 index into lights, -1 for mesh faces
    face_source_index: np.ndarray  # (F,) int32 face index in the prim's faceVertexCounts
    face_reflectance: np.ndarray  # (F, 3) float64 in [0, 1)
    face_emission: np.ndarray  # (F, 3) float64 radiance, W sr^-1 m^-2
    face_double_sided: np.ndarray  # (F,) bool: emits and receives on both sides

    triangles: np.ndarray  # (T, 3) int32 into points, a triangulation of every face
    triangle_face: np.ndarray  # (T,) int32 face of each triangle

    meshes: list[MeshInfo] = field(default_factory=list)
    lights: list[LightInfo] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    face_max_edge: np.ndarray | None = None
    """(F,) float64, metres: longest element edge on the face (``radiosity:maxEdgeLength``),
    NaN where not authored (the stage-wide setting applies).  ``None`` at
    construction means "all NaN"."""
    face_min_area: np.ndarray | None = None
    """(F,) float64, square metres: smallest element area on the face
    (``radiosity:minElementArea``), NaN where not authored.  ``None`` at
    construction means "all NaN"."""

    source_files: list = field(default_factory=list)
    """Files besides the USD layers that the reader read (textures, light textures): their
    resolved paths, in the order first read.  A bake records their hashes (staleness)."""
    textures: list = field(default_factory=list)
    """Decoded ``UsdUVTexture`` images feeding ``diffuseColor``
    (:class:`radiosity_usd.io.textures.Texture`), indexed by ``face_texture``."""
    face_texture: np.ndarray | None = None
    """(F,) int32 texture giving the face's reflectance, -1 for none; a textured
    face's ``face_reflectance`` holds the texture's mean.  ``None``: all -1."""
    corner_st: np.ndarray | None = None
    """(C, 2) float64 texture coordinates per face corner (aligned with
    ``face_vertices``; the primvar the face's texture reads), NaN where none.
    ``None``: all NaN."""
    color_space: str = "lin_rec709_scene"
    """The working colour space (an OpenUSD colour-space name): every colour of
    the Scene is linear in it, and the bake is written in it."""

    def __post_init__(self) -> None:
        F = self.n_faces
        if self.face_max_edge is None:
            self.face_max_edge = np.full(F, np.nan)
        if self.face_min_area is None:
            self.face_min_area = np.full(F, np.nan)
        if self.face_texture is None:
            self.face_texture = np.full(F, -1, np.int32)
        if self.corner_st is None:
            self.corner_st = np.full((int(self.face_offsets[-1]) if F >= 0 else 0, 2), np.nan)

    # ----------------------------------------------------------------- queries
    @property
    def n_faces(self) -> int:
        return int(self.face_offsets.shape[0] - 1)

    def face_label(self, face: int) -> str:
        """Human-readable origin of a face: ``/prim/path face 12``."""
        m = int(self.face_mesh[face])
        if m >= 0:
            return f"{self.meshes[m].prim_path} face {int(self.face_source_index[face])}"
        li = int(self.face_light[face])
        if li >= 0:
            return f"{self.lights[li].prim_path} (light)"
        return f"face {face}"

    def scene_diagonal(self) -> float:
        """Length (metres) of the bounding-box diagonal of all points."""
        if self.points.shape[0] == 0:
            return 0.0
        return float(np.linalg.norm(self.points.max(axis=0) - self.points.min(axis=0)))

    def validate(self) -> None:
        """Check shapes, dtypes, index ranges and value ranges; raise SceneError."""
        P = self.points.shape[0]
        F = self.n_faces
        _expect(self.points, (P, 3), np.float64, "points")
        _expect(self.local_points, (P, 3), np.float64, "local_points")
        _expect(self.face_offsets, (F + 1,), np.int32, "face_offsets")
        _expect(self.face_vertices, (int(self.face_offsets[-1]) if F >= 0 else 0,), np.int32, "face_vertices")
        for name, dt in (
            ("face_kind", np.int8),
            ("face_mesh", np.int32),
            ("face_light", np.int32),
            ("face_source_index", np.int32),
            ("face_double_sided", np.bool_),
            ("face_max_edge", np.float64),
            ("face_min_area", np.float64),
            ("face_texture", np.int32),
        ):
            _expect(getattr(self, name), (F,), dt, name)
        _expect(self.face_reflectance, (F, 3), np.float64, "face_reflectance")
        _expect(self.face_emission, (F, 3), np.float64, "face_emission")
        _expect(self.corner_st, (self.face_vertices.shape[0], 2), np.float64, "corner_st")
        if F and (self.face_texture.min() < -1 or self.face_texture.max() >= len(self.textures)):
            raise SceneError("Scene.face_texture indexes past Scene.textures")
        T = self.triangles.shape[0]
        _expect(self.triangles, (T, 3), np.int32, "triangles")
        _expect(self.triangle_face, (T,), np.int32, "triangle_face")
        if not np.all(np.isfinite(self.points)):
            raise SceneError("scene points contain NaN or infinite values")
        if F and (np.any(np.diff(self.face_offsets) < 3) or self.face_offsets[0] != 0):
            raise SceneError("every face needs at least 3 vertices")
        if self.face_vertices.size and (self.face_vertices.min() < 0 or self.face_vertices.max() >= P):
            raise SceneError("face vertex index out of range")
        if T and (self.triangles.min() < 0 or self.triangles.max() >= P):
            raise SceneError("triangle vertex index out of range")
        if T and (self.triangle_face.min() < 0 or self.triangle_face.max() >= F):
            raise SceneError("triangle face index out of range")
        if np.any(~np.isfinite(self.face_reflectance)) or np.any(self.face_reflectance < 0) or np.any(self.face_reflectance >= 1):
            raise SceneError("reflectance must lie in [0, 1)")
        if np.any(~np.isfinite(self.face_emission)) or np.any(self.face_emission < 0):
            raise SceneError("emission must be finite and non-negative")
        if F and not np.all(np.isin(self.face_kind, FACE_KINDS)):
            raise SceneError(f"face_kind must be one of {FACE_KINDS} (FACE_KIND_*)")
        occ = self.face_kind == FACE_KIND_OCCLUDER
        if np.any(self.face_emission[occ] != 0) or np.any(self.face_reflectance[occ] != 0):
            raise SceneError("occluder faces (FACE_KIND_OCCLUDER) must have zero reflectance and emission")
        for name, unit in (("face_max_edge", "m"), ("face_min_area", "m^2")):
            a = getattr(self, name)
            set_ = ~np.isnan(a)
            if np.any(~np.isfinite(a[set_])) or np.any(a[set_] <= 0):
                raise SceneError(f"Scene.{name} must be NaN (not set) or a positive finite value in {unit}")


def _expect(a: np.ndarray, shape: tuple, dtype, name: str) -> None:
    if not isinstance(a, np.ndarray) or a.shape != shape or a.dtype != dtype:
        got = (getattr(a, "shape", None), getattr(a, "dtype", None))
        raise SceneError(f"Scene.{name}: expected shape {shape} dtype {np.dtype(dtype)}, got {got}")
    if a.ndim and not a.flags.c_contiguous:
        raise SceneError(f"Scene.{name}: expected a C-contiguous array")


def scene_from_polygons(
    points,
    faces,
    *,
    reflectance=DEFAULT_REFLECTANCE,
    emission=(0.0, 0.0, 0.0),
    double_sided=False,
    prim_path: str = "/Mesh",
) -> Scene:
    """A one-mesh Scene from convex polygons given directly in world metres.

    points : (P, 3) metres; faces : list of vertex-index lists (convex, front by the
    right-hand rule); reflectance / emission : one RGB triple or one per face
    (emission is radiance L_e, W sr^-1 m^-2).  Used by tests and Python callers
    that do not start from a USD file.
    """
    pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    F = len(faces)
    counts = np.array([len(f) for f in faces], np.int64)
    offsets = np.zeros(F + 1, np.int32)
    offsets[1:] = np.cumsum(counts)
    fv = np.ascontiguousarray(np.concatenate([np.asarray(f, np.int32) for f in faces]) if F else np.zeros(0, np.int32))
    tris, tface = [], []
    for i, f in enumerate(faces):
        for k in range(1, len(f) - 1):
            tris.append((f[0], f[k], f[k + 1]))
            tface.append(i)
    rho = np.ascontiguousarray(np.broadcast_to(np.asarray(reflectance, np.float64), (F, 3)))
    emi = np.ascontiguousarray(np.broadcast_to(np.asarray(emission, np.float64), (F, 3)))
    ds = np.ascontiguousarray(np.broadcast_to(np.asarray(double_sided, np.bool_), (F,)))
    mesh = MeshInfo(
        prim_path=prim_path,
        instance_roots=(),
        point_start=0,
        point_stop=pts.shape[0],
        face_start=0,
        face_stop=F,
        world_from_local=np.eye(4),
        double_sided=bool(ds.all()) if F else False,
        flip_winding=False,
        subdivision_scheme="none",
    )
    scene = Scene(
        meters_per_unit=1.0,
        up_axis="Z",
        time_code=None,
        root_layer="",
        points=pts,
        local_points=pts.copy(),
        face_offsets=offsets,
        face_vertices=fv,
        face_kind=np.zeros(F, np.int8),
        face_mesh=np.zeros(F, np.int32),
        face_light=np.full(F, -1, np.int32),
        face_source_index=np.arange(F, dtype=np.int32),
        face_reflectance=rho.copy(),
        face_emission=emi.copy(),
        face_double_sided=ds.copy(),
        triangles=np.array(tris, np.int32).reshape(-1, 3),
        triangle_face=np.array(tface, np.int32),
        meshes=[mesh],
    )
    scene.validate()
    return scene
