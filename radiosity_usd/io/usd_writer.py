"""Write a radiosity bake back to USD, and check what was written.

The output is a new layer over the input (the input as its sublayer; ``flatten``:
one standalone stage instead): every baked mesh is overridden with its refined
topology, ``primvars:displayColor`` and the raw radiance, the attributes that the
new topology would contradict are blocked or carried over, and the layer is
written atomically.  ``validate_output`` runs OpenUSD's validators and the
writer's own mesh checks.  The rules, and why each is so: ``docs/output.md``.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import secrets
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdShade, UsdValidation, Vt

from ..errors import OutputError, SceneError

_log = logging.getLogger("radiosity_usd")

#: name of the raw outgoing radiance primvar (W sr^-1 m^-2, linear, per vertex)
RADIANCE_PRIMVAR = "primvars:radiosity:radiance"
DISPLAY_COLOR_PRIMVAR = "primvars:displayColor"

#: file extensions the writer can produce (``.usd`` is written as crate)
USD_EXTENSIONS = (".usda", ".usdc", ".usd")

#: non-primvar Mesh attributes whose element count depends on the topology
TOPOLOGY_DEPENDENT_ATTRIBUTES = (
    "holeIndices",
    "cornerIndices",
    "cornerSharpnesses",
    "creaseIndices",
    "creaseLengths",
    "creaseSharpnesses",
    "normals",
    "velocities",
    "accelerations",
)

#: primvar interpolations whose element count depends on the topology
_TOPOLOGY_INTERPOLATIONS = frozenset(("uniform", "varying", "vertex", "faceVarying"))

#: root-layer (stage) metadata copied from the input when authored there
STAGE_METADATA_KEYS = (
    "defaultPrim",
    "metersPerUnit",
    "upAxis",
    "kilogramsPerUnit",
    "startTimeCode",
    "endTimeCode",
    "startFrame",
    "endFrame",
    "timeCodesPerSecond",
    "framesPerSecond",
    "framePrecision",
    "colorConfiguration",
    "colorManagementSystem",
    "renderSettingsPrimPath",
    "expressionVariables",
    "fallbackPrimTypes",
)


@dataclass
class MeshBake:
    """The baked result for one ``UsdGeom.Mesh`` occurrence.

    ``n`` points, ``f`` faces, ``k = face_vertex_counts.sum()`` face-vertices.
    """

    prim_path: str
    """Path of the mesh on the composed input stage (may be inside an instance)."""
    instance_roots: tuple[str, ...]
    """Instanceable ancestors to de-instance, outermost first; ``()`` if none."""
    points: np.ndarray
    """(n, 3) float64, the mesh's local space, stage units."""
    face_vertex_counts: np.ndarray
    """(f,) int32, every count >= 3."""
    face_vertex_indices: np.ndarray
    """(k,) int32 into ``points``, in the mesh's authored orientation."""
    radiance: np.ndarray
    """(n, 3) float64 outgoing radiance, linear, W sr^-1 m^-2."""
    display_color: np.ndarray
    """(n, 3) float64, linear, what viewers should show."""
    face_parent: np.ndarray | None = None
    """Optional (f,) int32: index of the input face (in the input's
    ``faceVertexCounts``) each new face lies in.  When given, face GeomSubsets
    are remapped instead of deactivated."""
    double_sided: bool | None = None
    """Optional: author ``uniform bool doubleSided`` with this value (e.g. False
    when the bake holds separate front and back faces); ``None`` leaves it as
    authored."""


# --------------------------------------------------------------------------- writing
def write_bake(
    input_path,
    output_path,
    meshes: list[MeshBake],
    *,
    custom_layer_data: dict,
    flatten: bool = False,
    variant_set: bool = True,
    color_space: str | None = None,
    time_code: float | None = None,
) -> None:
    """Write ``meshes`` as a layer over ``input_path`` (or flattened) to ``output_path``.

    ``meshes`` is a list (values authored as defaults) or a dict ``{time code:
    list}`` (a frame range: values authored as time samples, the time range
    recorded on the layer unless the input sets it).  ``color_space`` (an
    OpenUSD colour-space name) is recorded as the ``colorSpace`` of the written
    colours; ``time_code`` is when the input's surface values (st, normals)
    carried onto the new vertices are read (``None``: the default time, else
    the earliest sample).

    Raises ``OutputError`` (one line, naming the path or prim) for a bad output
    path, inconsistent ``MeshBake`` data or unsupported ``custom_layer_data``;
    ``SceneError`` when the input cannot be opened.  The input is never modified.
    """
    input_abs, output_abs, ext = _check_paths(input_path, output_path)
    stage = _open_input(input_abs)
    _check_not_a_dependency(stage, output_abs)
    dictionary = _to_vt_dictionary(custom_layer_data, "customLayerData")

    output_dir = os.path.dirname(output_abs)
    sublayer = input_abs if flatten else _relative_asset_path(input_abs, output_dir)
    layer = Sdf.Layer.CreateAnonymous("radiosity_bake" + ext)
    layer.subLayerPaths.append(sublayer)
    _copy_stage_metadata(stage, layer)
    layer.customLayerData = dictionary

    if isinstance(meshes, dict):  # a frame range: {time code: [MeshBake, ...]} as time samples
        frames = sorted(meshes.items())
        if not frames:
            raise OutputError(f"{output_path}: no frames to write")
        for key, default in (("startTimeCode", frames[0][0]), ("endTimeCode", frames[-1][0])):
            if key not in layer.pseudoRoot.ListInfoKeys():
                layer.pseudoRoot.SetInfo(key, float(default))
    else:
        frames = [(time_code, meshes)]
    every: dict[str, MeshBake] = {}
    for t, frame_meshes in frames:
        seen: set[str] = set()
        for bake in frame_meshes:
            if bake.prim_path in seen:
                raise OutputError(f"{bake.prim_path}: baked twice; give each mesh occurrence one MeshBake")
            seen.add(bake.prim_path)
            every.setdefault(bake.prim_path, bake)
            _author_mesh(layer, stage, bake, color_space=color_space, time_code=t,
                         as_sample=isinstance(meshes, dict))
    if variant_set and every:
        _author_bake_variants(layer, stage, list(every.values()))

    if flatten:
        composed = Usd.Stage.Open(layer, load=Usd.Stage.LoadAll)
        result = composed.Flatten(False)
    else:
        result = layer
    _export_atomically(result, output_abs, ext)


#: the variant set that switches between the baked light and the user's materials
BAKE_VARIANT_SET = "radiosityBake"
BAKE_VARIANTS = ("baked", "original")
#: name of the scope, inside the ``baked`` variant, that holds the unlit material
UNLIT_SCOPE = "RadiosityBake"


def _author_bake_variants(layer: Sdf.Layer, stage: Usd.Stage, meshes: list[MeshBake]) -> None:
    """A ``radiosityBake`` variant set on the default prim (or on each baked mesh's
    root prim when it is not under the default prim).

    ``baked`` (selected) binds every baked mesh, and its material-bind GeomSubsets,
    to an unlit ``UsdPreviewSurface``: diffuse and specular 0, ``emissiveColor``
    read from ``primvars:displayColor`` by a ``UsdPrimvarReader_float3``, so Storm
    shows the baked light whatever lights are on.  ``original`` is empty: the
    user's own bindings (and lights) apply.  The baked geometry and primvars are
    outside the variants, so both variants show the refined meshes.
    """
    default = stage.GetDefaultPrim()
    groups: dict = {}
    for bake in meshes:
        p = Sdf.Path(bake.prim_path)
        root = default.GetPath() if default and p.HasPrefix(default.GetPath()) else p.GetPrefixes()[0]
        groups.setdefault(root, []).append(bake)
    T = Sdf.ValueTypeNames
    for root, bakes in groups.items():
        root_spec = Sdf.CreatePrimInLayer(layer, root)
        if BAKE_VARIANT_SET not in root_spec.variantSetNameList.prependedItems:
            root_spec.variantSetNameList.prependedItems.append(BAKE_VARIANT_SET)
        root_spec.variantSelections[BAKE_VARIANT_SET] = BAKE_VARIANTS[0]
        Sdf.CreatePrimInLayer(layer, root.AppendVariantSelection(BAKE_VARIANT_SET, BAKE_VARIANTS[1]))
        vroot = root.AppendVariantSelection(BAKE_VARIANT_SET, BAKE_VARIANTS[0])
        scope_name = UNLIT_SCOPE
        k = 1
        root_prim = stage.GetPrimAtPath(root)
        while root_prim and root_prim.GetChild(scope_name):
            scope_name = f"{UNLIT_SCOPE}_{k}"
            k += 1
        scope = _def(layer, vroot.AppendChild(scope_name), "Scope")
        mat_v = scope.path.AppendChild("UnlitMaterial")
        mat = _def(layer, mat_v, "Material")
        surf = _def(layer, mat_v.AppendChild("Surface"), "Shader")
        reader = _def(layer, mat_v.AppendChild("DisplayColorReader"), "Shader")
        _set(surf, "info:id", T.Token, "UsdPreviewSurface", variability=Sdf.VariabilityUniform)
        _set(surf, "inputs:diffuseColor", T.Color3f, Gf.Vec3f(0, 0, 0))
        _set(surf, "inputs:useSpecularWorkflow", T.Int, 1)
        _set(surf, "inputs:specularColor", T.Color3f, Gf.Vec3f(0, 0, 0))
        _set(surf, "inputs:roughness", T.Float, 1.0)
        emissive = _set(surf, "inputs:emissiveColor", T.Color3f, Gf.Vec3f(0, 0, 0))
        Sdf.AttributeSpec(surf, "outputs:surface", T.Token)
        _set(reader, "info:id", T.Token, "UsdPrimvarReader_float3", variability=Sdf.VariabilityUniform)
        _set(reader, "inputs:varname", T.String, "displayColor")
        _set(reader, "inputs:fallback", T.Float3, Gf.Vec3f(0, 0, 0))
        Sdf.AttributeSpec(reader, "outputs:result", T.Float3)
        composed_mat = root.AppendChild(scope_name).AppendChild("UnlitMaterial")
        emissive.connectionPathList.explicitItems.append(
            composed_mat.AppendChild("DisplayColorReader").AppendProperty("outputs:result"))
        mat_out = Sdf.AttributeSpec(mat, "outputs:surface", T.Token)
        mat_out.connectionPathList.explicitItems.append(composed_mat.AppendChild("Surface").AppendProperty("outputs:surface"))
        # Variant opinions are weaker than the input's local ones (it is a sublayer of this
        # layer's stack), so per-mesh bindings in the variant would lose to the meshes' own
        # bindings.  One binding on the root, strongerThanDescendants, wins over every
        # descendant binding (GeomSubsets included) and is the root's only binding opinion
        # unless the input binds the root itself.
        spec = Sdf.CreatePrimInLayer(layer, vroot)
        spec.SetInfo("apiSchemas", Sdf.TokenListOp.Create(prependedItems=["MaterialBindingAPI"]))
        rel = Sdf.RelationshipSpec(spec, "material:binding", custom=False)
        rel.targetPathList.explicitItems.append(composed_mat)
        rel.SetInfo("bindMaterialAs", UsdShade.Tokens.strongerThanDescendants)
        if root_prim and root_prim.HasRelationship("material:binding") and \
                root_prim.GetRelationship("material:binding").HasAuthoredTargets():
            _log.warning("%s binds a material itself; the %s=baked variant cannot override it", root, BAKE_VARIANT_SET)


def _def(layer: Sdf.Layer, path: Sdf.Path, type_name: str) -> Sdf.PrimSpec:
    spec = Sdf.CreatePrimInLayer(layer, path)
    spec.specifier = Sdf.SpecifierDef
    spec.typeName = type_name
    return spec


def _check_paths(input_path, output_path) -> tuple[str, str, str]:
    input_abs = os.path.abspath(os.fspath(input_path))
    output_abs = os.path.abspath(os.fspath(output_path))
    if not os.path.isfile(input_abs):
        raise SceneError(f"{input_abs}: input file not found")
    ext = os.path.splitext(output_abs)[1].lower()
    if ext not in USD_EXTENSIONS:
        raise OutputError(
            f"{output_abs}: unsupported output extension {ext or '(none)'!r}; use one of {', '.join(USD_EXTENSIONS)}"
        )
    if os.path.realpath(input_abs) == os.path.realpath(output_abs) or (
        os.path.exists(output_abs) and os.path.samefile(input_abs, output_abs)
    ):
        raise OutputError(f"{output_abs}: output is the input file; choose another output path")
    if os.path.isdir(output_abs):
        raise OutputError(f"{output_abs}: output path is a directory; give a file name ending in {ext or '.usda'}")
    output_dir = os.path.dirname(output_abs)
    if not os.path.isdir(output_dir):
        raise OutputError(f"{output_abs}: output directory {output_dir} does not exist; create it first")
    if not os.access(output_dir, os.W_OK | os.X_OK):
        raise OutputError(f"{output_abs}: output directory {output_dir} is not writable")
    return input_abs, output_abs, ext


def _open_input(input_abs: str) -> Usd.Stage:
    try:
        stage = Usd.Stage.Open(input_abs, load=Usd.Stage.LoadAll)
    except Tf.ErrorException as e:
        raise SceneError(f"{input_abs}: cannot open as a USD stage: {_one_line(str(e))}") from None
    if stage is None:
        raise SceneError(f"{input_abs}: cannot open as a USD stage")
    return stage


def _check_not_a_dependency(stage: Usd.Stage, output_abs: str) -> None:
    """Refuse to overwrite a layer the input itself is composed from."""
    out_real = os.path.realpath(output_abs)
    for used in stage.GetUsedLayers():
        real = used.realPath
        if real and os.path.realpath(real) == out_real:
            raise OutputError(
                f"{output_abs}: the input stage is composed from this file; choose another output path"
            )


def _relative_asset_path(target: str, anchor_dir: str) -> str:
    """``target`` as an asset path relative to ``anchor_dir`` (``./x`` or ``../x``).

    Relative only when the two share a directory below the file-system root
    (so moving a project folder keeps the output working); absolute otherwise.
    """
    target_real, anchor_real = os.path.realpath(target), os.path.realpath(anchor_dir)
    try:
        common = os.path.commonpath([target_real, anchor_real])
    except ValueError:  # different drives on Windows
        return Path(target_real).as_posix()
    if os.path.dirname(common) == common:  # only the root (or drive) in common
        return Path(target_real).as_posix()
    rel = Path(os.path.relpath(target_real, anchor_real)).as_posix()
    return rel if rel.startswith("../") else "./" + rel


def _copy_stage_metadata(stage: Usd.Stage, layer: Sdf.Layer) -> None:
    src = stage.GetRootLayer().pseudoRoot
    dst = layer.pseudoRoot
    for key in STAGE_METADATA_KEYS:
        if src.HasInfo(key):
            dst.SetInfo(key, src.GetInfo(key))
    # always declare the metrics, as composed (fallbacks included)
    if not dst.HasInfo("metersPerUnit"):
        dst.SetInfo("metersPerUnit", float(UsdGeom.GetStageMetersPerUnit(stage)))
    if not dst.HasInfo("upAxis"):
        dst.SetInfo("upAxis", str(UsdGeom.GetStageUpAxis(stage)))


def _author_mesh(layer: Sdf.Layer, stage: Usd.Stage, bake: MeshBake, *, color_space: str | None = None,
                 time_code: float | None = None, as_sample: bool = False) -> None:
    """Author one mesh's bake; ``as_sample``: as time samples at ``time_code`` (a frame of a range)."""
    t = time_code if as_sample else None
    path = bake.prim_path
    if not Sdf.Path.IsValidPathString(path) or not (Sdf.Path(path).IsAbsolutePath() and Sdf.Path(path).IsPrimPath()):
        raise OutputError(f"{path!r}: not an absolute prim path")
    prim = stage.GetPrimAtPath(path)
    if not prim:
        raise OutputError(f"{path}: no such prim on the input stage")
    if not prim.IsA(UsdGeom.Mesh):
        raise OutputError(f"{path}: is a {prim.GetTypeName() or 'typeless prim'}, not a Mesh")
    points, counts, indices, radiance, display = _checked_arrays(bake)
    old_face_count = _face_count(UsdGeom.Mesh(prim))
    face_parent = _checked_face_parent(bake, counts.shape[0], old_face_count)

    # 1. de-instance: every instanceable ancestor, outermost first
    for root in _instance_roots(prim, bake):
        Sdf.CreatePrimInLayer(layer, root).instanceable = False

    # 2. the new geometry and colours
    spec = Sdf.CreatePrimInLayer(layer, path)
    T = Sdf.ValueTypeNames
    _set(spec, "points", T.Point3fArray, Vt.Vec3fArray.FromNumpy(points), time=t)
    _set(spec, "faceVertexCounts", T.IntArray, Vt.IntArray.FromNumpy(counts), time=t)
    _set(spec, "faceVertexIndices", T.IntArray, Vt.IntArray.FromNumpy(indices), time=t)
    extent = np.stack([points.min(axis=0), points.max(axis=0)])
    _set(spec, "extent", T.Float3Array, Vt.Vec3fArray.FromNumpy(extent), time=t)
    _set(spec, "subdivisionScheme", T.Token, UsdGeom.Tokens.none, variability=Sdf.VariabilityUniform)
    if bake.double_sided is not None:
        _set(spec, "doubleSided", T.Bool, bool(bake.double_sided), variability=Sdf.VariabilityUniform)
    authored = {
        DISPLAY_COLOR_PRIMVAR: _set(spec, DISPLAY_COLOR_PRIMVAR, T.Color3fArray, Vt.Vec3fArray.FromNumpy(display),
                                    time=t),
        RADIANCE_PRIMVAR: _set(spec, RADIANCE_PRIMVAR, T.Color3fArray, Vt.Vec3fArray.FromNumpy(radiance),
                               custom=True, time=t),
    }
    for attr_spec in authored.values():
        attr_spec.SetInfo("interpolation", UsdGeom.Tokens.vertex)

    if color_space:
        for attr_spec in authored.values():
            attr_spec.SetInfo("colorSpace", color_space)

    # 3. carry surface values (st, normals, ...) onto the new corners where the
    #    parent faces are known; block the rest of what the new topology invalidates
    carried = _carry_surface_values(spec, prim, bake, face_parent, points, indices, time_code, t) \
        if face_parent is not None else set()
    for name in TOPOLOGY_DEPENDENT_ATTRIBUTES:
        if name not in carried:
            _block_if_authored(spec, prim.GetAttribute(name))
    for pv in UsdGeom.PrimvarsAPI(prim).GetPrimvars():
        name = pv.GetAttr().GetName()
        if name in authored:
            _block_if_authored(spec, pv.GetIndicesAttr())
            if pv.HasAuthoredElementSize() and pv.GetElementSize() != 1:
                authored[name].SetInfo("elementSize", 1)
        elif name in carried:
            _block_if_authored(spec, pv.GetIndicesAttr())
        elif pv.GetInterpolation() in _TOPOLOGY_INTERPOLATIONS:
            _block_if_authored(spec, pv.GetAttr())
            _block_if_authored(spec, pv.GetIndicesAttr())

    # 4. GeomSubsets: remap face subsets when the parent faces are known, else deactivate
    for child in prim.GetFilteredChildren(Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)):
        if not child.IsA(UsdGeom.Subset):
            continue
        subset = UsdGeom.Subset(child)
        child_spec = Sdf.CreatePrimInLayer(layer, child.GetPath())
        if face_parent is not None and subset.GetElementTypeAttr().Get() == UsdGeom.Tokens.face:
            old = _resolved_array(subset.GetIndicesAttr())
            new = np.flatnonzero(np.isin(face_parent, np.asarray(old, dtype=np.int64))).astype(np.int32)
            _set(child_spec, "indices", T.IntArray, Vt.IntArray.FromNumpy(new), time=t)
        else:
            child_spec.active = False


#: scalar types of values that interpolate (others, e.g. int or token primvars, are blocked)
_INTERPOLABLE_SCALARS = ("float", "double", "half", "texCoord", "color", "normal", "vector", "point")


def _carry_surface_values(spec, prim, bake, face_parent, points, indices, time_code, sample_time=None) -> set:
    """Author, on the new topology, every float-valued primvar (and ``normals``) of the
    input mesh whose values live on its surface: ``uniform`` values are copied
    from each new face's parent face; ``vertex``, ``varying`` and ``faceVarying``
    values are interpolated barycentrically (in the parent face's triangulation)
    at every new face corner and written ``faceVarying``.  Normals are
    renormalised.  Returns the names authored (their ``:indices`` get blocked)."""
    from ..geometry import triangulate_faces
    from ..surface_values import interpolate_corner_values, locate_in_mesh

    mesh = UsdGeom.Mesh(prim)
    tc = Usd.TimeCode.Default() if time_code is None else Usd.TimeCode(time_code)

    def value(attr):
        v = attr.Get(tc)
        if v is None and time_code is None and attr.GetNumTimeSamples():
            v = attr.Get(attr.GetTimeSamples()[0])
        return v

    old_pts = np.asarray(value(mesh.GetPointsAttr()) or [], np.float64).reshape(-1, 3)
    old_counts = np.asarray(value(mesh.GetFaceVertexCountsAttr()) or [], np.int64)
    old_indices = np.asarray(value(mesh.GetFaceVertexIndicesAttr()) or [], np.int64)
    if old_pts.size == 0 or old_counts.size == 0 or old_counts.sum() != old_indices.size:
        return set()
    candidates = []
    for pv in UsdGeom.PrimvarsAPI(prim).GetPrimvars():
        name = pv.GetAttr().GetName()
        if name in (DISPLAY_COLOR_PRIMVAR, RADIANCE_PRIMVAR) or name.startswith("primvars:skel:"):
            continue
        if pv.GetInterpolation() in _TOPOLOGY_INTERPOLATIONS and pv.HasValue():
            candidates.append((name, pv.GetAttr(), pv.GetInterpolation(), pv.GetElementSize(), pv))
    normals = mesh.GetNormalsAttr()
    if normals and normals.HasAuthoredValue():
        candidates.append(("normals", normals, mesh.GetNormalsInterpolation(), 1, None))
    if not candidates:
        return set()

    offsets = np.zeros(old_counts.size + 1, np.int64)
    np.cumsum(old_counts, out=offsets[1:])
    tris, tri_face = triangulate_faces(old_pts, offsets, old_indices)
    F = old_counts.size
    # every new face corner located in its parent face (the parent of a corner of new face j is face_parent[j])
    loc = locate_in_mesh(old_pts, offsets, old_indices, tris, tri_face, points[indices],
                         np.repeat(face_parent.astype(np.int64), 3))
    if np.any(loc.triangle < 0):
        return set()

    carried = set()
    for name, attr, interp, element_size, pv in candidates:
        type_name = attr.GetTypeName()
        if not type_name.isArray or not any(str(type_name.scalarType).startswith(p) for p in _INTERPOLABLE_SCALARS):
            continue
        raw = pv.ComputeFlattened(tc) if pv is not None else value(attr)
        if raw is None and pv is not None and time_code is None and attr.GetNumTimeSamples():
            raw = pv.ComputeFlattened(attr.GetTimeSamples()[0])
        if raw is None or len(raw) == 0:
            continue
        v = np.asarray(raw, np.float64)
        n_items = v.shape[0] // max(element_size, 1)
        flat = v.reshape(n_items, -1)
        if interp == UsdGeom.Tokens.uniform:
            if n_items != F:
                continue
            new = flat[face_parent]
            new_interp = UsdGeom.Tokens.uniform
        else:
            if interp == UsdGeom.Tokens.faceVarying:
                if n_items != old_indices.size:
                    continue
                corner_values = flat
            else:
                if n_items != old_pts.shape[0]:
                    continue
                corner_values = flat[old_indices]
            new = interpolate_corner_values(loc, corner_values)
            new_interp = UsdGeom.Tokens.faceVarying
        if str(type_name.role) == "Normal" and new.shape[1] == 3:
            length = np.linalg.norm(new, axis=1, keepdims=True)
            new = np.where(length > 0, new / np.where(length > 0, length, 1.0), new)
        shape = (-1,) + tuple(np.asarray(raw[0]).shape) if np.asarray(raw[0]).ndim else (-1,)
        array_class = type_name.type.pythonClass
        try:
            vt_value = array_class.FromNumpy(np.ascontiguousarray(new.reshape(shape)).astype(
                np.float16 if "half" in str(type_name.scalarType) else
                np.float64 if "double" in str(type_name.scalarType) else np.float32))
        except Exception:  # a type Vt cannot build from numpy: leave it blocked
            continue
        attr_spec = _set(spec, name, type_name, vt_value, variability=attr.GetVariability(), custom=attr.IsCustom(),
                         time=sample_time)
        attr_spec.SetInfo("interpolation", new_interp)
        carried.add(name)
    return carried


def _checked_arrays(bake: MeshBake):
    path = bake.prim_path

    def as_array(name, value, dtype, ndim):
        try:
            a = np.asarray(value)
        except Exception:  # noqa: BLE001 - anything numpy refuses is a bad input
            raise OutputError(f"{path}: MeshBake.{name} is not an array") from None
        if a.ndim != ndim or (ndim == 2 and a.shape[1] != 3):
            want = "(n, 3)" if ndim == 2 else "(m,)"
            raise OutputError(f"{path}: MeshBake.{name} has shape {a.shape}, expected {want}")
        if dtype is np.int32:
            if a.size and not np.issubdtype(a.dtype, np.integer):
                raise OutputError(f"{path}: MeshBake.{name} must hold integers, got {a.dtype}")
            if a.size and (a.min() < np.iinfo(np.int32).min or a.max() > np.iinfo(np.int32).max):
                raise OutputError(f"{path}: MeshBake.{name} does not fit in int32")
            return np.ascontiguousarray(a, dtype=np.int32)
        if not np.issubdtype(a.dtype, np.number) or np.issubdtype(a.dtype, np.complexfloating):
            raise OutputError(f"{path}: MeshBake.{name} must hold real numbers, got {a.dtype}")
        f = np.ascontiguousarray(a, dtype=np.float32)
        if not np.all(np.isfinite(f)):
            raise OutputError(f"{path}: MeshBake.{name} has NaN or infinite values (or values beyond float32)")
        return f

    points = as_array("points", bake.points, np.float32, 2)
    counts = as_array("face_vertex_counts", bake.face_vertex_counts, np.int32, 1)
    indices = as_array("face_vertex_indices", bake.face_vertex_indices, np.int32, 1)
    radiance = as_array("radiance", bake.radiance, np.float32, 2)
    display = as_array("display_color", bake.display_color, np.float32, 2)
    n = points.shape[0]
    if counts.shape[0] == 0:
        raise OutputError(f"{path}: MeshBake has no faces")
    if counts.min() < 3:
        raise OutputError(f"{path}: MeshBake.face_vertex_counts has a face with fewer than 3 vertices")
    if int(counts.sum()) != indices.shape[0]:
        raise OutputError(
            f"{path}: MeshBake.face_vertex_counts sums to {int(counts.sum())} "
            f"but face_vertex_indices has {indices.shape[0]} entries"
        )
    if indices.min() < 0 or indices.max() >= n:
        raise OutputError(f"{path}: MeshBake.face_vertex_indices out of range [0, {n})")
    for name, a in (("radiance", radiance), ("display_color", display)):
        if a.shape[0] != n:
            raise OutputError(f"{path}: MeshBake.{name} has {a.shape[0]} rows, expected one per point ({n})")
    return points, counts, indices, radiance, display


def _checked_face_parent(bake: MeshBake, n_faces: int, old_face_count: int) -> np.ndarray | None:
    if bake.face_parent is None:
        return None
    fp = np.asarray(bake.face_parent)
    if fp.shape != (n_faces,) or (fp.size and not np.issubdtype(fp.dtype, np.integer)):
        raise OutputError(f"{bake.prim_path}: MeshBake.face_parent must be ({n_faces},) integers, got {fp.shape} {fp.dtype}")
    if fp.size and (fp.min() < 0 or fp.max() >= old_face_count):
        raise OutputError(f"{bake.prim_path}: MeshBake.face_parent out of range [0, {old_face_count}) of the input faces")
    return fp.astype(np.int64)


def _instance_roots(prim: Usd.Prim, bake: MeshBake) -> list[str]:
    """Caller's roots plus every instanceable ancestor found on the stage, outermost first."""
    mesh_path = prim.GetPath()
    roots: set[Sdf.Path] = set()
    for root in bake.instance_roots:
        p = Sdf.Path(root) if Sdf.Path.IsValidPathString(root) else Sdf.Path()
        if p.isEmpty or not p.IsPrimPath() or not mesh_path.HasPrefix(p):
            raise OutputError(f"{bake.prim_path}: instance root {root!r} is not an ancestor of the mesh")
        roots.add(p)
    q = prim
    while q and not q.IsPseudoRoot():
        if q.IsInstance():
            roots.add(q.GetPath())
        q = q.GetParent()
    return [str(p) for p in sorted(roots, key=lambda p: p.pathElementCount)]


def _face_count(mesh: UsdGeom.Mesh) -> int:
    return len(_resolved_array(mesh.GetFaceVertexCountsAttr()))


def _resolved_array(attr: Usd.Attribute):
    """Value at the default time, else at the earliest time sample, else empty."""
    value = attr.Get(Usd.TimeCode.Default())
    if value is None:
        samples = attr.GetTimeSamples()
        if samples:
            value = attr.Get(samples[0])
    return value if value is not None else []


def _set(spec: Sdf.PrimSpec, name: str, type_name, value, *, variability=Sdf.VariabilityVarying, custom=False,
         time: float | None = None):
    """Author ``value`` as the default, or as a time sample at ``time`` (varying attributes only)."""
    attr = spec.attributes.get(name)
    if attr is None:
        attr = Sdf.AttributeSpec(spec, name, type_name, variability, custom)
    if time is None or variability == Sdf.VariabilityUniform:
        attr.default = value
    else:
        spec.layer.SetTimeSample(attr.path, float(time), value)
    return attr


def _block_if_authored(spec: Sdf.PrimSpec, attr: Usd.Attribute) -> None:
    if not attr or not attr.HasAuthoredValue():
        return
    type_name = attr.GetTypeName()
    _set(spec, attr.GetName(), type_name, Sdf.ValueBlock(), variability=attr.GetVariability(), custom=attr.IsCustom())


def _export_layer(layer: Sdf.Layer, path: str) -> None:
    """Export ``layer`` to ``path`` (format from the extension); raise on failure."""
    try:
        ok = layer.Export(path)
    except Tf.ErrorException as e:
        raise OutputError(f"{path}: export failed: {_one_line(str(e))}") from None
    if not ok:
        raise OutputError(f"{path}: export failed")


def _export_atomically(layer: Sdf.Layer, output_abs: str, ext: str) -> None:
    directory, name = os.path.split(output_abs)
    stem = name[: -len(ext)] if name.lower().endswith(ext) else name
    tmp = os.path.join(directory, f".{stem}.tmp-{os.getpid()}-{secrets.token_hex(4)}{ext}")
    try:
        _export_layer(layer, tmp)
        try:
            os.replace(tmp, output_abs)
        except OSError as e:
            raise OutputError(f"{output_abs}: cannot replace the output: {e.strerror or e}") from None
    except BaseException:
        with contextlib.suppress(OSError):
            os.remove(tmp)
        raise
    # a layer of that name already open in this process would shadow the new file
    open_layer = Sdf.Layer.Find(output_abs)
    if open_layer is not None and not open_layer.dirty:
        open_layer.Reload(True)


# ------------------------------------------------------------- customLayerData
def _to_vt_dictionary(data, where: str) -> dict:
    if not isinstance(data, dict):
        raise OutputError(f"{where}: expected a dict, got {type(data).__name__}")
    out = {}
    for key, value in data.items():
        if not isinstance(key, str) or not key:
            raise OutputError(f"{where}: keys must be non-empty strings, got {key!r}")
        out[key] = _to_vt_value(value, f"{where}.{key}")
    return out


def _to_vt_value(value, where: str):
    if isinstance(value, np.ndarray):
        if value.ndim != 1:
            raise OutputError(f"{where}: only 1-d arrays are supported, got shape {value.shape}")
        value = value.tolist()
    elif isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, dict):
        return _to_vt_dictionary(value, where)
    if isinstance(value, (bool, str)):
        return value
    if isinstance(value, int):
        if not -(2**63) <= value < 2**63:
            raise OutputError(f"{where}: integer {value} does not fit in 64 bits")
        return value
    if isinstance(value, float):
        if not math.isfinite(value):
            raise OutputError(f"{where}: non-finite float {value}")
        return value
    if isinstance(value, (list, tuple)):
        items = [v.item() if isinstance(v, np.generic) else v for v in value]
        if all(isinstance(v, str) for v in items):
            return Vt.StringArray(items)
        if all(isinstance(v, bool) for v in items):
            return Vt.BoolArray(items)
        if all(isinstance(v, int) and not isinstance(v, bool) for v in items):
            if all(-(2**31) <= v < 2**31 for v in items):
                return Vt.IntArray(items)
            if all(-(2**63) <= v < 2**63 for v in items):
                return Vt.Int64Array(items)
            raise OutputError(f"{where}: integer list does not fit in 64 bits")
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in items):
            if not all(math.isfinite(v) for v in items):
                raise OutputError(f"{where}: list holds non-finite floats")
            return Vt.DoubleArray([float(v) for v in items])
        raise OutputError(f"{where}: lists must hold only str, only bool, or only numbers")
    raise OutputError(f"{where}: unsupported value type {type(value).__name__}; use str, int, float, bool, lists or dicts")


def _from_vt_value(value):
    if isinstance(value, dict):
        return {k: _from_vt_value(v) for k, v in value.items()}
    if hasattr(value, "__len__") and not isinstance(value, (str, bytes)):
        return [_from_vt_value(v) for v in value]
    return value


def read_custom_layer_data(path) -> dict:
    """The root layer's ``customLayerData`` of ``path`` as plain Python (lists, dicts)."""
    layer = Sdf.Layer.FindOrOpen(os.fspath(path))
    if layer is None:
        raise OutputError(f"{path}: cannot open as a USD layer")
    return _from_vt_value(dict(layer.customLayerData))


# --------------------------------------------------------------------------- validation
def validator_names() -> list[str]:
    """Names of the ``pxr.UsdValidation`` validators ``validate_output`` runs."""
    return sorted(v.GetMetadata().name for v in _validators())


def _validators():
    # GetOrLoadAllValidators returns only those whose plugin loads; a validator
    # that needs a plugin this USD build lacks is therefore skipped.
    return UsdValidation.ValidationRegistry().GetOrLoadAllValidators()


def validate_output(path, *, baseline=None) -> list[str]:
    """One-line problems of the stage at ``path``; ``[]`` means valid.

    ``baseline``: optional path of the input stage; problems it already has
    (same validator, error, sites and message) are left out.
    """
    problems = _problems(os.fspath(path))
    if baseline is not None:
        known = {key for key, _ in _problems(os.fspath(baseline))}
        problems = [(key, msg) for key, msg in problems if key not in known]
    return [msg for _, msg in problems]


def _problems(path: str) -> list[tuple[tuple, str]]:
    try:
        stage = Usd.Stage.Open(path, load=Usd.Stage.LoadAll)
    except Tf.ErrorException as e:
        stage = None
        reason = _one_line(str(e))
    else:
        reason = ""
    if stage is None:
        msg = f"{path}: cannot open as a USD stage" + (f": {reason}" if reason else "")
        return [(("open",), msg)]
    root_id = stage.GetRootLayer().identifier
    found: list[tuple[tuple, str]] = []

    context = UsdValidation.ValidationContext(_validators())
    for error in context.Validate(stage):
        if error.GetType() != UsdValidation.ValidationErrorType.Error:
            continue
        validator = error.GetValidator()
        vname = validator.GetMetadata().name if validator else ""
        sites = []
        for site in error.GetSites():
            if site.IsProperty():
                sites.append(str(site.GetProperty().GetPath()))
            elif site.IsPrim():
                sites.append(str(site.GetPrim().GetPath()))
        message = _one_line(error.GetErrorAsString())
        key = ("validator", vname, error.GetName(), tuple(sorted(sites)), message.replace(f"root layer <{root_id}>", "root layer <root>"))
        found.append((key, message))

    for prim in Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)):
        if prim.IsA(UsdGeom.Mesh):
            found.extend(_mesh_problems(UsdGeom.Mesh(prim)))
    # one message per problem, order kept
    unique = dict.fromkeys(found)
    return list(unique)


def _mesh_problems(mesh: UsdGeom.Mesh) -> list[tuple[tuple, str]]:
    path = str(mesh.GetPath())
    pts_attr, fvc_attr, fvi_attr = mesh.GetPointsAttr(), mesh.GetFaceVertexCountsAttr(), mesh.GetFaceVertexIndicesAttr()
    topo_attrs = (pts_attr, fvc_attr, fvi_attr)
    primvars = [pv for pv in UsdGeom.PrimvarsAPI(mesh).GetPrimvarsWithValues()
                if pv.GetInterpolation() in _TOPOLOGY_INTERPOLATIONS]
    times: set[float] = set()
    for attr in (*topo_attrs, mesh.GetHoleIndicesAttr()):
        times.update(attr.GetTimeSamples())
    for pv in primvars:
        times.update(pv.GetAttr().GetTimeSamples())
        times.update(pv.GetIndicesAttr().GetTimeSamples())

    out: list[tuple[tuple, str]] = []
    for t in [Usd.TimeCode.Default()] + [Usd.TimeCode(s) for s in sorted(times)]:
        at = "" if t.IsDefault() else f" at time {t.GetValue():g}"
        topo = [_value_at(a, t) for a in topo_attrs]
        if any(v is _SKIP for v in topo):
            continue  # only time samples: checked at those times
        points, counts, indices = topo
        n_points, n_faces, n_fv = len(points), len(counts), len(indices)
        ok, reason = UsdGeom.Mesh.ValidateTopology(Vt.IntArray(indices), Vt.IntArray(counts), n_points)
        if not ok:
            out.append((("topology", path, reason), f"{path}: invalid topology{at}: {reason}"))
        holes = _value_at(mesh.GetHoleIndicesAttr(), t)
        if holes is not _SKIP and len(holes) and (min(holes) < 0 or max(holes) >= n_faces):
            out.append((("holes", path), f"{path}: holeIndices{at} out of range [0, {n_faces})"))
        expected = {"vertex": n_points, "varying": n_points, "uniform": n_faces, "faceVarying": n_fv}
        what = {"vertex": "point", "varying": "point", "uniform": "face", "faceVarying": "face-vertex"}
        for pv in primvars:
            interp = pv.GetInterpolation()
            values = _value_at(pv.GetAttr(), t)
            if values is _SKIP or values is None:
                continue
            size = max(pv.GetElementSize(), 1)
            name = pv.GetAttr().GetName()
            want = expected[interp] * size
            if pv.IsIndexed():
                idx = _value_at(pv.GetIndicesAttr(), t)
                if idx is _SKIP:
                    continue
                count, label = len(idx), f"{name}:indices"
                if len(idx) and (min(idx) < 0 or max(idx) >= len(values)):
                    out.append((("primvar-index", path, name),
                                f"{path}: {name}:indices{at} out of range [0, {len(values)})"))
            else:
                count, label = _length(values), name
            if count != want:
                out.append((("primvar", path, name, interp),
                            f"{path}: {label} ({interp}) has {count} elements{at}, "
                            f"expected {want} (one per {what[interp]}"
                            f"{f' times elementSize {size}' if size != 1 else ''})"))
    # face subsets: indices must name existing faces
    n_faces_default = len(_resolved_array(fvc_attr))
    for subset in UsdGeom.Subset.GetAllGeomSubsets(mesh):
        if subset.GetElementTypeAttr().Get() != UsdGeom.Tokens.face:
            continue
        idx = _resolved_array(subset.GetIndicesAttr())
        if len(idx) and (min(idx) < 0 or max(idx) >= n_faces_default):
            spath = str(subset.GetPath())
            out.append((("subset", spath), f"{spath}: GeomSubset indices out of range [0, {n_faces_default}) faces"))
    return out


_SKIP = object()


def _value_at(attr: Usd.Attribute, t: Usd.TimeCode):
    """The attribute's value at ``t``; ``[]`` when it has none; ``_SKIP`` at the
    default time for an attribute that only has time samples."""
    if not attr:
        return []
    value = attr.Get(t)
    if value is None:
        if t.IsDefault() and attr.GetNumTimeSamples():
            return _SKIP
        return []
    return value


def _length(value) -> int:
    try:
        return len(value)
    except TypeError:
        return 1


def _one_line(text: str) -> str:
    return " ".join(str(text).split())
