"""Canonical sample scenes, written to USD by one call each.

Like Mitsuba's ``cornell_box()``, these builders are shared by the tests, the
docs, the examples and ``samples/build_samples.py``, so that every place means
the same scene by the same name.  Each builder writes one USD file and returns
its path.

Conventions of every scene (those of the reader, see DESIGN.md):

* a material is a ``UsdShade.Material`` with a ``UsdPreviewSurface`` shader;
  ``inputs:diffuseColor`` is the reflectance rho in [0, 1) and
  ``inputs:emissiveColor`` the emitted radiance L_e in W sr^-1 m^-2 (Lambertian,
  from the front side only unless the mesh is ``doubleSided``); the radiosity of
  an emitter is ``pi * L_e`` in W m^-2;
* the front of a face is the right-hand-rule side of its authored vertex order
  (``orientation = rightHanded``);
* lengths are stage units; one stage unit is ``metersPerUnit`` metres;
* meshes author ``subdivisionScheme = "none"`` and ``extent``;
* ``world_transform`` is a (4, 4) matrix in USD's row-vector convention
  (``p_world = [p, 1] @ M``, translation in the last row), authored as a single
  ``xformOp:transform`` on the root Xform above the geometry.  A transform with
  a negative determinant mirrors the scene; the reader then flips the faces so
  that the documented fronts stay fronts.

The analytic references (``*_form_factor``, ``*_irradiance``,
``furnace_box_radiosity``) use numpy only; they give the exact answers quoted in
``samples/README.md`` and in each file's ``customLayerData``.

The Cornell box data are the Cornell University Program of Computer Graphics
"Cornell Box Data" (https://www.graphics.cornell.edu/online/box/data.html),
"provided for public use"; the transcription, its provenance and the derived
linear-sRGB colours come from the corpus file ``cornell_box_data.json``
(a copy is kept in ``samples/``), built by the corpus tools
``build_cornell_usda.py`` / ``cornell_spectra_to_rgb.py``, whose structure the
Cornell builder below follows.
"""

from __future__ import annotations

import math
import os
import pathlib

import numpy as np
from pxr import Gf, Kind, Sdf, Tf, Usd, UsdGeom, UsdLux, UsdShade, Vt

from ..errors import OutputError, SceneError, SchemaError
from ..geometry import newell_vectors

__all__ = [
    "CORNELL_LIGHT_REPRESENTATIONS",
    "CORNELL_SOURCE",
    "cornell_box",
    "emitter_with_blocker",
    "emitter_with_blocker_irradiance",
    "furnace_box",
    "furnace_box_radiosity",
    "parallel_squares",
    "parallel_squares_form_factor",
    "parallel_squares_irradiance",
    "point_to_parallel_rectangle_form_factor",
]

PathLike = str | os.PathLike

#: tolerance (relative to a face's size) of the builders' own winding checks
_WINDING_TOLERANCE = 1e-9

#: key of the provenance dictionary every builder writes into ``customLayerData``
PROVENANCE_KEY = "radiosity_usd:sample"

_USD_SUFFIXES = (".usda", ".usdc", ".usd")


# --------------------------------------------------------------------------
# analytic references (numpy only)
# --------------------------------------------------------------------------

def furnace_box_radiosity(*, reflectance=0.5, emission=1.0) -> np.ndarray:
    """Exact radiosity B (W m^-2) everywhere in the closed furnace box.

    Every wall emits B_e = pi * L_e and reflects rho; in a closed box every
    point sees the walls with a total form factor of 1, so B = B_e + rho * B,
    i.e. ``B = pi * L_e / (1 - rho)``.  ``reflectance`` and ``emission``
    (L_e, W sr^-1 m^-2) are scalars or RGB triples; returns (3,) float64.
    """
    rho = _as_rgb(reflectance, "reflectance", reflectance_like=True)
    le = _as_rgb(emission, "emission")
    return math.pi * le / (1.0 - rho)


def _corner_form_factor(u, v, h):
    # Differential element to a parallel u x v rectangle, the element's normal
    # through one corner (Howell, "A Catalog of Radiation Heat Transfer
    # Configuration Factors", B-3).  Odd in u and in v, so signed extents add.
    a = u / h
    b = v / h
    sa = np.sqrt(1.0 + a * a)
    sb = np.sqrt(1.0 + b * b)
    return (a / sa * np.arctan(b / sa) + b / sb * np.arctan(a / sb)) / (2.0 * np.pi)


def point_to_parallel_rectangle_form_factor(points_xy, rect_min, rect_max, height) -> np.ndarray:
    """Form factor from differential elements to an axis-aligned parallel rectangle.

    points_xy : (..., 2) float64, element positions projected on the rectangle's
        plane (any length unit);
    rect_min, rect_max : (2,) corners of the rectangle, same unit;
    height : float > 0, distance between the element's plane and the rectangle,
        same unit.  The element faces the rectangle and the rectangle faces it.
    Returns (...,) float64, dimensionless, 0 for an empty rectangle.
    """
    p = np.asarray(points_xy, dtype=np.float64)
    lo = np.asarray(rect_min, dtype=np.float64)
    hi = np.asarray(rect_max, dtype=np.float64)
    if height <= 0:
        raise SchemaError(f"height must be > 0, got {height}")
    hi = np.maximum(hi, lo)
    x0, y0 = lo[..., 0] - p[..., 0], lo[..., 1] - p[..., 1]
    x1, y1 = hi[..., 0] - p[..., 0], hi[..., 1] - p[..., 1]
    # inclusion-exclusion over the four corners (Howell B-3 with signed sides)
    return (_corner_form_factor(x1, y1, height) - _corner_form_factor(x0, y1, height)
            - _corner_form_factor(x1, y0, height) + _corner_form_factor(x0, y0, height))


def parallel_squares_form_factor(*, side=1.0, distance=1.0) -> float:
    """Exact form factor between two directly opposed parallel squares.

    Howell's catalog C-11 (parallel, directly opposed rectangles) with
    X = Y = side / distance; dimensionless.  For side = distance = 1 it is
    0.199825.
    """
    if side <= 0 or distance <= 0:
        raise SchemaError(f"side and distance must be > 0, got side={side}, distance={distance}")
    x = y = side / distance
    x2, y2 = x * x, y * y
    f = (math.log(math.sqrt((1 + x2) * (1 + y2) / (1 + x2 + y2)))
         + x * math.sqrt(1 + y2) * math.atan(x / math.sqrt(1 + y2))
         + y * math.sqrt(1 + x2) * math.atan(y / math.sqrt(1 + x2))
         - x * math.atan(x) - y * math.atan(y))
    return 2.0 * f / (math.pi * x * y)


def parallel_squares_irradiance(points_xy, *, side=1.0, distance=1.0, emission=1.0 / math.pi) -> np.ndarray:
    """Exact irradiance (W m^-2) on the receiver of :func:`parallel_squares`.

    points_xy : (..., 2) receiver positions in stage units (the receiver lies at
    z = 0, the emitter side x side square at z = distance, both centred on the
    z axis).  ``emission`` is L_e (scalar or RGB).  The emitter has rho = 0, so
    there is no interreflection: irradiance = pi * L_e * F(point -> emitter), and
    the receiver's radiosity is ``receiver_reflectance`` times it.  Returns
    (..., 3) float64.
    """
    le = _as_rgb(emission, "emission")
    h = 0.5 * side
    f = point_to_parallel_rectangle_form_factor(points_xy, (-h, -h), (h, h), distance)
    return np.asarray(f)[..., None] * (math.pi * le)


def emitter_with_blocker_irradiance(points_xy, *, emission=1.0 / math.pi, emitter_size=1.0,
                                    blocker_size=0.5, blocker_height=0.25, blocker_shift=0.0,
                                    receiver_height=1.0) -> np.ndarray:
    """Exact irradiance (W m^-2) on the receiver plane of :func:`emitter_with_blocker`.

    points_xy : (..., 2) receiver positions in stage units.  The blocker is
    parallel to the emitter, so seen from a receiver point P its shadow on the
    emitter plane is again a square: the blocker scaled by
    ``H / (H - blocker_height)`` about P (H = ``receiver_height``).  The visible
    part of the emitter is the emitter minus its intersection with that square,
    and form factors of rectangles add, so
    ``F = F(emitter) - F(emitter n shadow)`` exactly.  Nothing reflects
    (rho = 0 everywhere), so irradiance = pi * L_e * F.  Returns (..., 3) float64.
    """
    _check_blocker_geometry(emitter_size, blocker_size, blocker_height, receiver_height)
    le = _as_rgb(emission, "emission")
    p = np.asarray(points_xy, dtype=np.float64)
    H = float(receiver_height)
    e = 0.5 * emitter_size
    f_emitter = point_to_parallel_rectangle_form_factor(p, (-e, -e), (e, e), H)
    # project the blocker from P onto the emitter plane z = 0
    scale = H / (H - blocker_height)
    centre = np.array([blocker_shift, 0.0])
    c = p + (centre - p) * scale
    half = 0.5 * blocker_size * scale
    lo = np.maximum(c - half, -e)
    hi = np.minimum(c + half, e)
    f_shadow = point_to_parallel_rectangle_form_factor(p, lo, np.maximum(hi, lo), H)
    return np.asarray(f_emitter - f_shadow)[..., None] * (math.pi * le)


# --------------------------------------------------------------------------
# builders
# --------------------------------------------------------------------------

def furnace_box(path: PathLike, *, size=(1.0, 1.0, 1.0), reflectance=0.5, emission=1.0,
                meters_per_unit=1.0, world_transform=None, split_meshes=False) -> pathlib.Path:
    """A closed box whose six walls face inward, all emitting and reflecting alike.

    path : where to write the file (.usda, .usdc or .usd); parent folders are made.
    size : (3,) edge lengths along x, y, z in stage units; the box is centred on
        the origin.  Z up.
    reflectance : rho in [0, 1), scalar (grey) or RGB; ``inputs:diffuseColor``.
    emission : L_e in W sr^-1 m^-2, scalar (grey) or RGB; ``inputs:emissiveColor``.
    meters_per_unit : metres per stage unit (``metersPerUnit``).
    world_transform : None or (4, 4) row-vector matrix on ``/World``.
    split_meshes : False: one mesh ``/World/Box`` with 6 quads sharing 8 points
        (every edge is shared by exactly two faces); True: an Xform ``/World/Box``
        with six one-quad meshes ``XNeg, XPos, YNeg, YPos, ZNeg, ZPos``.

    Every wall is bound to the one material ``/World/Materials/Wall``; walls are
    single-sided.  Exact answer: ``B = pi * L_e / (1 - rho)`` everywhere
    (:func:`furnace_box_radiosity`), independent of size, units and transform.
    """
    size = _as_positive_vector(size, "size", 3)
    rho = _as_rgb(reflectance, "reflectance", reflectance_like=True)
    le = _as_rgb(emission, "emission")
    stage, world = _new_stage(UsdGeom.Tokens.z, meters_per_unit, world_transform, "/World")
    mat = _preview_material(stage, "/World/Materials/Wall", diffuse=rho, emissive=le)

    half = 0.5 * size
    # corner k has coordinates (+-half) with bit 0 -> x, bit 1 -> y, bit 2 -> z
    corners = np.array([[(-1) ** (1 - ((k >> a) & 1)) * half[a] for a in range(3)] for k in range(8)])
    faces = {}
    for axis, (u, v) in enumerate(((1, 2), (2, 0), (0, 1))):
        # (u, v, axis) is a cyclic permutation of (x, y, z), so the loop
        # (0,0) (1,0) (1,1) (0,1) in (u, v) has right-hand normal +axis
        for side, name in ((0, "Neg"), (1, "Pos")):
            loop = []
            for bu, bv in ((0, 0), (1, 0), (1, 1), (0, 1)):
                loop.append((side << axis) | (bu << u) | (bv << v))
            if side == 1:          # the +axis wall must face -axis (inward)
                loop.reverse()
            faces["XYZ"[axis] + name] = loop

    box_centre = np.zeros(3)
    if split_meshes:
        UsdGeom.Xform.Define(stage, "/World/Box")
        for name, loop in faces.items():
            pts = corners[loop]
            _check_faces_face(pts[None], box_centre, toward=True, what=f"/World/Box/{name}")
            _define_mesh(stage, f"/World/Box/{name}", pts, [4], [0, 1, 2, 3], mat)
    else:
        idx = [i for loop in faces.values() for i in loop]
        _check_faces_face(corners[np.array(list(faces.values()))], box_centre, toward=True, what="/World/Box")
        _define_mesh(stage, "/World/Box", corners, [4] * 6, idx, mat)

    params = dict(size=size, reflectance=rho, emission=le, meters_per_unit=meters_per_unit,
                  world_transform=world_transform, split_meshes=bool(split_meshes))
    b = furnace_box_radiosity(reflectance=rho, emission=le)
    _finish(stage, world, "furnace_box", params,
            {"radiosity_W_m2": b},
            "Furnace box: a closed box, six inward-facing walls, each with diffuseColor = rho and "
            "emissiveColor = L_e. Exact radiosity everywhere: B = pi L_e / (1 - rho) = %s W/m^2."
            % _fmt(b))
    return _export(stage, path)


def parallel_squares(path: PathLike, *, side=1.0, distance=1.0, emission=1.0 / math.pi,
                     receiver_reflectance=0.0, meters_per_unit=1.0, world_transform=None) -> pathlib.Path:
    """Two directly opposed parallel squares: an emitter facing down above a receiver facing up.

    path : where to write the file.
    side : edge length of both squares, stage units.
    distance : height of the emitter ``/World/Emitter`` above the receiver
        ``/World/Receiver`` (at z = 0), stage units; both centred on the z axis.  Z up.
    emission : L_e of the emitter in W sr^-1 m^-2 (scalar or RGB); the default
        1/pi gives an emitter radiosity of 1 W m^-2.  The emitter has rho = 0.
    receiver_reflectance : rho of the receiver (scalar or RGB); it emits nothing.
    meters_per_unit, world_transform : as in :func:`furnace_box`.

    Both meshes are single quads, single-sided.  Exact answers (no
    interreflection, since the emitter does not reflect): receiver-to-emitter
    form factor :func:`parallel_squares_form_factor` (0.199825 for side =
    distance); irradiance at a receiver point :func:`parallel_squares_irradiance`
    (0.239456 W m^-2 at the centre for the defaults); receiver radiosity =
    receiver_reflectance x irradiance.
    """
    if side <= 0 or distance <= 0:
        raise SchemaError(f"parallel_squares: side and distance must be > 0, got side={side}, distance={distance}")
    le = _as_rgb(emission, "emission")
    rho_r = _as_rgb(receiver_reflectance, "receiver_reflectance", reflectance_like=True)
    stage, world = _new_stage(UsdGeom.Tokens.z, meters_per_unit, world_transform, "/World")
    m_e = _preview_material(stage, "/World/Materials/Emitter", diffuse=np.zeros(3), emissive=le)
    m_r = _preview_material(stage, "/World/Materials/Receiver", diffuse=rho_r, emissive=np.zeros(3))
    h = 0.5 * side
    square = np.array([[-h, -h], [h, -h], [h, h], [-h, h]])   # counter-clockwise seen from +z
    receiver = np.column_stack([square, np.zeros(4)])
    emitter = np.column_stack([square[::-1], np.full(4, float(distance))])
    _check_faces_normal(receiver[None], (0, 0, 1), "/World/Receiver")
    _check_faces_normal(emitter[None], (0, 0, -1), "/World/Emitter")
    _define_mesh(stage, "/World/Emitter", emitter, [4], [0, 1, 2, 3], m_e)
    _define_mesh(stage, "/World/Receiver", receiver, [4], [0, 1, 2, 3], m_r)

    f = parallel_squares_form_factor(side=side, distance=distance)
    e_c = parallel_squares_irradiance((0.0, 0.0), side=side, distance=distance, emission=le)
    params = dict(side=float(side), distance=float(distance), emission=le, receiver_reflectance=rho_r,
                  meters_per_unit=meters_per_unit, world_transform=world_transform)
    _finish(stage, world, "parallel_squares", params,
            {"form_factor_receiver_to_emitter": f,
             "irradiance_receiver_centre_W_m2": e_c,
             "irradiance_receiver_mean_W_m2": math.pi * le * f,
             "radiosity_receiver_mean_W_m2": rho_r * math.pi * le * f},
            "Parallel squares: emitter (side %g, facing down, rho 0) at z = %g above a receiver facing up "
            "at z = 0. Exact form factor %.6f; irradiance at the receiver centre %s W/m^2."
            % (side, distance, f, _fmt(e_c)))
    return _export(stage, path)


def emitter_with_blocker(path: PathLike, *, emission=1.0 / math.pi, emitter_size=1.0, blocker_size=0.5,
                         blocker_height=0.25, blocker_shift=0.0, receiver_height=1.0, receiver_size=3.0,
                         receiver_divisions=1, meters_per_unit=1.0, world_transform=None) -> pathlib.Path:
    """The blocking setting of the thesis, section 3.3 (Fig. 3.16; shifted: Fig. 3.17).

    path : where to write the file.
    emission : L_e of the emitter in W sr^-1 m^-2 (scalar or RGB); default 1/pi
        (emitter radiosity 1 W m^-2).
    emitter_size : edge of the square emitter ``/World/Emitter`` at z = 0, facing
        +z, centred on the origin, rho = 0; stage units.
    blocker_size : edge of the black (rho = 0), double-sided square
        ``/World/Blocker`` at z = ``blocker_height``, stage units.
    blocker_shift : shift of the blocker along +x, stage units (the thesis'
        Fig. 3.17 uses 0.25).
    receiver_height : height of the receiver plane ``/World/Receiver``, facing
        down (-z), rho = 0, stage units; it only records the light.
    receiver_size : edge of the square receiver, centred above the origin.
    receiver_divisions : the receiver is an n x n grid of quads (n =
        receiver_divisions) sharing (n + 1)^2 points, so per-vertex results map
        the shadow even without refinement.
    meters_per_unit, world_transform : as in :func:`furnace_box`.  Z up.

    Exact irradiance on the receiver: :func:`emitter_with_blocker_irradiance`
    (0.116139 W m^-2 at the centre for the defaults, against 0.239456 without
    the blocker).
    """
    _check_blocker_geometry(emitter_size, blocker_size, blocker_height, receiver_height)
    if receiver_size <= 0:
        raise SchemaError(f"emitter_with_blocker: receiver_size must be > 0, got {receiver_size}")
    n = int(receiver_divisions)
    if n < 1 or n != receiver_divisions:
        raise SchemaError(f"emitter_with_blocker: receiver_divisions must be an integer >= 1, got {receiver_divisions}")
    le = _as_rgb(emission, "emission")
    stage, world = _new_stage(UsdGeom.Tokens.z, meters_per_unit, world_transform, "/World")
    m_e = _preview_material(stage, "/World/Materials/Emitter", diffuse=np.zeros(3), emissive=le)
    m_b = _preview_material(stage, "/World/Materials/Blocker", diffuse=np.zeros(3), emissive=np.zeros(3))
    m_r = _preview_material(stage, "/World/Materials/Receiver", diffuse=np.zeros(3), emissive=np.zeros(3))

    ccw = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])  # counter-clockwise seen from +z
    emitter = np.column_stack([ccw * emitter_size, np.zeros(4)])
    blocker = np.column_stack([ccw[::-1] * blocker_size + (blocker_shift, 0.0), np.full(4, float(blocker_height))])
    _check_faces_normal(emitter[None], (0, 0, 1), "/World/Emitter")
    _define_mesh(stage, "/World/Emitter", emitter, [4], [0, 1, 2, 3], m_e)
    # double-sided, so its winding does not matter; it is authored facing the emitter
    _define_mesh(stage, "/World/Blocker", blocker, [4], [0, 1, 2, 3], m_b, double_sided=True)

    g = (np.arange(n + 1) / n - 0.5) * receiver_size
    gx, gy = np.meshgrid(g, g, indexing="xy")            # point (i, j) -> index j * (n + 1) + i
    points = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, float(receiver_height))])
    quads = []
    for j in range(n):
        for i in range(n):
            a = j * (n + 1) + i
            # clockwise seen from +z = counter-clockwise seen from below: normal -z
            quads.append((a, a + (n + 1), a + (n + 1) + 1, a + 1))
    quads = np.array(quads)
    _check_faces_normal(points[quads], (0, 0, -1), "/World/Receiver")
    _define_mesh(stage, "/World/Receiver", points, [4] * len(quads), quads.ravel(), m_r)

    kw = dict(emission=le, emitter_size=emitter_size, blocker_size=blocker_size, blocker_height=blocker_height,
              blocker_shift=blocker_shift, receiver_height=receiver_height)
    e_c = emitter_with_blocker_irradiance((0.0, 0.0), **kw)
    params = dict(kw, receiver_size=float(receiver_size), receiver_divisions=n,
                  meters_per_unit=meters_per_unit, world_transform=world_transform)
    _finish(stage, world, "emitter_with_blocker", params,
            {"irradiance_receiver_centre_W_m2": e_c},
            "Emitter with blocker (Wong 1996, section 3.3): a %g x %g emitter at z = 0 facing +z, a black "
            "double-sided %g x %g blocker at z = %g (shifted %g in x), a black receiver plane facing down at "
            "z = %g. Exact irradiance at the receiver centre %s W/m^2."
            % (emitter_size, emitter_size, blocker_size, blocker_size, blocker_height, blocker_shift,
               receiver_height, _fmt(e_c)))
    return _export(stage, path)


#: the variants of the Cornell box's ``lightRepresentation`` variant set
CORNELL_LIGHT_REPRESENTATIONS = ("emissive_mesh", "rect_light", "both")

CORNELL_SOURCE = "https://www.graphics.cornell.edu/online/box/data.html"


def cornell_box(path: PathLike, *, light="emissive_mesh", light_offset=0.1, world_transform=None) -> pathlib.Path:
    """The Cornell box from the Cornell PCG's published measured data.

    path : where to write the file.
    light : the selected variant of the ``lightRepresentation`` variant set on
        ``/CornellBox`` (all three are authored):
        ``"emissive_mesh"`` (default): the light is the mesh
        ``/CornellBox/Geometry/light`` with an emissive material, no UsdLux;
        ``"rect_light"``: no light mesh, a ``UsdLux.RectLight``
        ``/CornellBox/Lights/CeilingLight`` of the same size, radiance and place,
        emitting down; ``"both"``: both (to test that a reader does not count
        the light twice).
    light_offset : the light (mesh and RectLight) is lowered this far below the
        ceiling plane y = 548.8, in stage units (mm), so that it is not coplanar
        with the ceiling; default 0.1 as in the corpus file, 0.0 gives the
        published position.
    world_transform : None or (4, 4) row-vector matrix on ``/CornellBox``.

    Geometry exactly as published: millimetres (``metersPerUnit`` 0.001), Y up,
    camera at z = -800 looking along +z; walls, floor and ceiling face the
    interior, the blocks' faces face outward, the light faces down (checked when
    building).  The published left (red) wall is not planar: its corner
    (556, 548.8, 559.2) lies 3.2 mm off the plane of the other three (0.8 mm from
    the best-fit plane); it is kept as published.  diffuseColor is the linear
    sRGB of the measured reflectance spectra under D65; emissiveColor of the
    light is the linear sRGB of its measured spectrum (relative units, as
    published; W sr^-1 m^-2 by the reader's convention).  Spectra are kept as
    custom attributes ``cornell:spectrum:*`` on the materials.  The camera uses
    the published 35 mm focal length and 25 mm x 25 mm film, authored in USD's
    tenths of a stage unit (350 and 250).
    """
    if light not in CORNELL_LIGHT_REPRESENTATIONS:
        raise SchemaError(f"cornell_box: light must be one of {CORNELL_LIGHT_REPRESENTATIONS}, got {light!r}")
    if not 0.0 <= light_offset < 10.0:
        raise SchemaError(f"cornell_box: light_offset must be in [0, 10) mm, got {light_offset}")
    stage, root = _new_stage(UsdGeom.Tokens.y, _CORNELL_METERS_PER_UNIT, world_transform, "/CornellBox")
    prim = root.GetPrim()
    Usd.ModelAPI(prim).SetKind(Kind.Tokens.assembly)
    prim.SetCustomDataByKey("source", CORNELL_SOURCE)

    _check_cornell_winding()
    UsdGeom.Scope.Define(stage, "/CornellBox/Materials")
    mats = {}
    for name in ("white", "red", "green"):
        mats[name] = _preview_material(stage, f"/CornellBox/Materials/{name}",
                                       diffuse=np.array(_CORNELL_LINEAR_SRGB_D65[name]), emissive=None)
        _add_spectrum(mats[name], _CORNELL_WAVELENGTHS_NM, _CORNELL_REFLECTANCE[name], "reflectance")
    mats["light"] = _preview_material(stage, "/CornellBox/Materials/light", diffuse=np.zeros(3),
                                      emissive=np.array(_CORNELL_LIGHT_LINEAR_SRGB))
    _add_spectrum(mats["light"], _CORNELL_LIGHT_SPECTRUM[0], _CORNELL_LIGHT_SPECTRUM[1], "emission")

    UsdGeom.Scope.Define(stage, "/CornellBox/Geometry")
    for name in ("floor", "ceiling", "back_wall", "right_wall", "left_wall", "short_block", "tall_block"):
        quads = np.array(_CORNELL_QUADS[name])
        _define_mesh(stage, f"/CornellBox/Geometry/{name}", quads.reshape(-1, 3), [4] * len(quads),
                     np.arange(4 * len(quads)), mats[_CORNELL_MATERIAL[name]])

    light_quad = np.array(_CORNELL_QUADS["light"][0]) - (0.0, light_offset, 0.0)
    vset = prim.GetVariantSets().AddVariantSet("lightRepresentation")
    for v in CORNELL_LIGHT_REPRESENTATIONS:
        vset.AddVariant(v)
    for v in CORNELL_LIGHT_REPRESENTATIONS:
        vset.SetVariantSelection(v)
        with vset.GetVariantEditContext():
            if v in ("emissive_mesh", "both"):
                _define_mesh(stage, "/CornellBox/Geometry/light", light_quad, [4], [0, 1, 2, 3], mats["light"])
            if v in ("rect_light", "both"):
                _define_cornell_rect_light(stage, light_quad)
    vset.SetVariantSelection(light)

    _define_cornell_camera(stage)
    params = dict(light=light, light_offset=float(light_offset), world_transform=world_transform)
    _finish(stage, root, "cornell_box", params, {},
            "Cornell Box built from the measured data at %s (geometry in mm, Y up), by "
            "radiosity_usd.scenes.samples.cornell_box. diffuseColor = linear sRGB of the measured reflectance under "
            "D65; light emission = linear sRGB of the measured light spectrum (relative units). The emissive "
            "light quad is lowered %g mm below the ceiling plane to avoid coplanar faces. Data: Cornell "
            "University Program of Computer Graphics, 'provided for public use'." % (CORNELL_SOURCE, light_offset))
    return _export(stage, path)


def _define_cornell_rect_light(stage, light_quad):
    UsdGeom.Scope.Define(stage, "/CornellBox/Lights")
    lt = UsdLux.RectLight.Define(stage, "/CornellBox/Lights/CeilingLight")
    c = light_quad.mean(axis=0)
    xf = UsdGeom.Xformable(lt)
    xf.AddTranslateOp().Set(Gf.Vec3d(*(round(float(x), 6) for x in c)))
    xf.AddRotateXOp().Set(-90.0)  # the light emits along its local -Z; rotateX(-90) maps it to world -Y (down)
    lt.CreateWidthAttr(float(np.ptp(light_quad[:, 0])))   # 130 mm along world X (local X)
    lt.CreateHeightAttr(float(np.ptp(light_quad[:, 2])))  # 105 mm along world Z (local Y)
    rgb = np.array(_CORNELL_LIGHT_LINEAR_SRGB)
    # radiance = intensity * color (normalize off, exposure 0) = the emissive mesh's L_e
    lt.CreateColorAttr(Gf.Vec3f(*(rgb / rgb.max())))
    lt.CreateIntensityAttr(float(rgb.max()))
    lt.CreateNormalizeAttr(False)


def _define_cornell_camera(stage):
    cam = UsdGeom.Camera.Define(stage, "/CornellBox/Camera")
    xf = UsdGeom.Xformable(cam)
    xf.AddTranslateOp().Set(Gf.Vec3d(*_CORNELL_CAMERA["position"]))
    xf.AddRotateYOp().Set(180.0)  # USD cameras look down local -Z and the Cornell camera along world +z
    cam.CreateProjectionAttr(UsdGeom.Tokens.perspective)
    # lens and filmback are in tenths of a stage unit (UsdGeomCamera, "Units of Measure")
    tenth = 0.1 * _CORNELL_METERS_PER_UNIT
    cam.CreateFocalLengthAttr(_CORNELL_CAMERA["focal_length_m"] / tenth)
    cam.CreateHorizontalApertureAttr(_CORNELL_CAMERA["film_width_height_m"][0] / tenth)
    cam.CreateVerticalApertureAttr(_CORNELL_CAMERA["film_width_height_m"][1] / tenth)
    cam.CreateClippingRangeAttr(Gf.Vec2f(1.0, 10000.0))


def _check_cornell_winding():
    # Right-hand normals of the published quads: walls, floor, ceiling and the
    # light toward the box centre (the light also straight down), blocks outward.
    centre = np.array(_CORNELL_BOX_CENTRE)
    for name, quads in _CORNELL_QUADS.items():
        q = np.array(quads)
        if name.endswith("_block"):
            _check_faces_face(q, q.reshape(-1, 3).mean(axis=0), toward=False, what=f"cornell {name}")
        else:
            _check_faces_face(q, centre, toward=True, what=f"cornell {name}")
    _check_faces_normal(np.array(_CORNELL_QUADS["light"]), (0, -1, 0), "cornell light")


def _add_spectrum(material, wavelengths, values, kind):
    p = material.GetPrim()
    p.CreateAttribute("cornell:spectrum:kind", Sdf.ValueTypeNames.Token, custom=True).Set(kind)
    p.CreateAttribute("cornell:spectrum:wavelengths_nm", Sdf.ValueTypeNames.FloatArray,
                      custom=True).Set(Vt.FloatArray([float(w) for w in wavelengths]))
    p.CreateAttribute("cornell:spectrum:values", Sdf.ValueTypeNames.FloatArray,
                      custom=True).Set(Vt.FloatArray([float(v) for v in values]))


# --------------------------------------------------------------------------
# authoring helpers
# --------------------------------------------------------------------------

def _new_stage(up_axis, meters_per_unit, world_transform, root_path):
    if not (isinstance(meters_per_unit, (int, float)) and math.isfinite(meters_per_unit) and meters_per_unit > 0):
        raise SchemaError(f"meters_per_unit must be a finite number > 0, got {meters_per_unit!r}")
    matrix = _as_world_matrix(world_transform)
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, up_axis)
    UsdGeom.SetStageMetersPerUnit(stage, float(meters_per_unit))
    root = UsdGeom.Xform.Define(stage, root_path)
    stage.SetDefaultPrim(root.GetPrim())
    if matrix is not None:
        root.AddTransformOp().Set(matrix)
    if root_path == "/World":
        UsdGeom.Scope.Define(stage, "/World/Materials")
    return stage, root


def _preview_material(stage, path, *, diffuse, emissive):
    mat = UsdShade.Material.Define(stage, path)
    sh = UsdShade.Shader.Define(stage, mat.GetPath().AppendChild("PreviewSurface"))
    sh.CreateIdAttr("UsdPreviewSurface")
    sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*map(float, diffuse)))
    if emissive is not None:
        sh.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*map(float, emissive)))
    # a pure diffuse surface: no specular lobe, fully rough
    sh.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(1.0)
    sh.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.0)
    sh.CreateInput("specularColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0.0, 0.0, 0.0))
    sh.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(1)
    mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
    return mat


def _define_mesh(stage, path, points, face_counts, face_indices, material, *, double_sided=False):
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray([int(c) for c in face_counts]))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray([int(i) for i in np.asarray(face_indices).ravel()]))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
    mesh.CreateDoubleSidedAttr(bool(double_sided))
    mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, pts.min(axis=0))),
                                         Gf.Vec3f(*map(float, pts.max(axis=0)))]))
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)
    return mesh


def _finish(stage, root, builder, params, analytic, doc):
    stage.GetRootLayer().documentation = doc
    info = {"builder": f"radiosity_usd.scenes.samples.{builder}",
            "parameters": {k: _to_vt(v) for k, v in params.items() if v is not None}}
    if analytic:
        info["analytic"] = {k: _to_vt(v) for k, v in analytic.items()}
    stage.GetRootLayer().customLayerData = {PROVENANCE_KEY: info}


def _export(stage, path):
    out = pathlib.Path(os.fspath(path))
    if out.suffix not in _USD_SUFFIXES:
        raise OutputError(f"{out}: a sample must be written to a {'/'.join(_USD_SUFFIXES)} file")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        ok = stage.GetRootLayer().Export(str(out))
    except (OSError, Tf.ErrorException) as exc:
        raise OutputError(f"{out}: cannot write the sample ({exc}); check that the folder is writable") from exc
    if not ok:
        raise OutputError(f"{out}: cannot write the sample; check that the folder is writable")
    return out


def _to_vt(value):
    if isinstance(value, (bool, str)):
        return value
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value)
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape == (4, 4):
        return Gf.Matrix4d(arr.tolist())
    if arr.ndim == 0:
        return float(arr)
    return Vt.DoubleArray([float(x) for x in arr.ravel()])


def _fmt(rgb):
    rgb = np.asarray(rgb, dtype=np.float64).ravel()
    if np.allclose(rgb, rgb[0]):
        return "%.6f" % rgb[0]
    return "(" + ", ".join("%.6f" % x for x in rgb) + ")"


# --------------------------------------------------------------------------
# validation and winding checks
# --------------------------------------------------------------------------

def _as_rgb(value, name, *, reflectance_like=False):
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(3, float(arr))
    if arr.shape != (3,) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise SchemaError(f"{name} must be a finite number >= 0 or an RGB triple of them, got {value!r}")
    if reflectance_like and np.any(arr >= 1.0):
        raise SchemaError(f"{name} is a reflectance and must lie in [0, 1), got {value!r}")
    return arr


def _as_positive_vector(value, name, n):
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,) or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise SchemaError(f"{name} must be {n} finite numbers > 0, got {value!r}")
    return arr


def _as_world_matrix(world_transform):
    if world_transform is None:
        return None
    m = np.asarray(world_transform, dtype=np.float64)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise SchemaError(f"world_transform must be a finite (4, 4) matrix, got shape {m.shape}")
    if not np.allclose(m[:, 3], (0.0, 0.0, 0.0, 1.0)):
        raise SchemaError("world_transform must be affine in USD's row-vector convention: last column "
                          "(0, 0, 0, 1), translation in the last row (transpose a column-vector matrix)")
    if abs(np.linalg.det(m[:3, :3])) < 1e-12:
        raise SchemaError("world_transform is singular (its 3x3 part has determinant 0)")
    return Gf.Matrix4d(m.tolist())


def _check_blocker_geometry(emitter_size, blocker_size, blocker_height, receiver_height):
    if emitter_size <= 0 or blocker_size <= 0:
        raise SchemaError(f"emitter_with_blocker: emitter_size and blocker_size must be > 0, "
                          f"got {emitter_size}, {blocker_size}")
    if not 0.0 < blocker_height < receiver_height:
        raise SchemaError(f"emitter_with_blocker: need 0 < blocker_height < receiver_height, "
                          f"got {blocker_height} and {receiver_height}")


def _newell_normals(faces):
    # area vectors of (f, k, 3) polygons (robust for the slightly non-planar published Cornell left wall)
    return 0.5 * newell_vectors(faces)


def _check_faces_face(faces, point, *, toward, what):
    # every face's right-hand normal must point toward `point` (or away from it)
    faces = np.asarray(faces, dtype=np.float64)
    n = _newell_normals(faces)
    d = np.asarray(point, dtype=np.float64) - faces.mean(axis=1)
    s = np.einsum("ij,ij->i", n, d) * (1.0 if toward else -1.0)
    scale = np.linalg.norm(n, axis=1) * np.linalg.norm(d, axis=1)
    bad = np.flatnonzero(s <= _WINDING_TOLERANCE * scale)
    if bad.size:
        raise SceneError(f"{what}: faces {bad.tolist()} are wound the wrong way (their right-hand normal "
                         f"points {'away from' if toward else 'toward'} {np.round(point, 3).tolist()})")


def _check_faces_normal(faces, direction, what):
    n = _newell_normals(faces)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    bad = np.flatnonzero(n @ np.asarray(direction, dtype=np.float64) < 1.0 - 1e-9)
    if bad.size:
        raise SceneError(f"{what}: faces {bad.tolist()} do not face {tuple(direction)}")


# --------------------------------------------------------------------------
# Cornell Box Data (Cornell University Program of Computer Graphics,
# https://www.graphics.cornell.edu/online/box/data.html, "provided for public
# use"), as transcribed in the corpus file cornell_box_data.json (copy in
# samples/, with the transcription's provenance).  Millimetres, Y up.
# --------------------------------------------------------------------------

_CORNELL_METERS_PER_UNIT = 0.001

#: centre of the box's bounding box, for the winding check
_CORNELL_BOX_CENTRE = (278.0, 274.4, 279.6)

_CORNELL_CAMERA = {
    "position": (278.0, 273.0, -800.0),
    "direction": (0.0, 0.0, 1.0),
    "up": (0.0, 1.0, 0.0),
    "focal_length_m": 0.035,
    "film_width_height_m": (0.025, 0.025),
}

_CORNELL_MATERIAL = {
    "floor": "white", "light": "light", "ceiling": "white", "back_wall": "white",
    "right_wall": "green", "left_wall": "red", "short_block": "white", "tall_block": "white",
}

# vertex lists as published; every one is wound as required (no fix needed)
_CORNELL_QUADS = {
    "floor": (
        ((552.8, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 559.2), (549.6, 0.0, 559.2)),
    ),
    "light": (
        ((343.0, 548.8, 227.0), (343.0, 548.8, 332.0), (213.0, 548.8, 332.0), (213.0, 548.8, 227.0)),
    ),
    "ceiling": (
        ((556.0, 548.8, 0.0), (556.0, 548.8, 559.2), (0.0, 548.8, 559.2), (0.0, 548.8, 0.0)),
    ),
    "back_wall": (
        ((549.6, 0.0, 559.2), (0.0, 0.0, 559.2), (0.0, 548.8, 559.2), (556.0, 548.8, 559.2)),
    ),
    "right_wall": (
        ((0.0, 0.0, 559.2), (0.0, 0.0, 0.0), (0.0, 548.8, 0.0), (0.0, 548.8, 559.2)),
    ),
    "left_wall": (
        ((552.8, 0.0, 0.0), (549.6, 0.0, 559.2), (556.0, 548.8, 559.2), (556.0, 548.8, 0.0)),
    ),
    "short_block": (
        ((130.0, 165.0, 65.0), (82.0, 165.0, 225.0), (240.0, 165.0, 272.0), (290.0, 165.0, 114.0)),
        ((290.0, 0.0, 114.0), (290.0, 165.0, 114.0), (240.0, 165.0, 272.0), (240.0, 0.0, 272.0)),
        ((130.0, 0.0, 65.0), (130.0, 165.0, 65.0), (290.0, 165.0, 114.0), (290.0, 0.0, 114.0)),
        ((82.0, 0.0, 225.0), (82.0, 165.0, 225.0), (130.0, 165.0, 65.0), (130.0, 0.0, 65.0)),
        ((240.0, 0.0, 272.0), (240.0, 165.0, 272.0), (82.0, 165.0, 225.0), (82.0, 0.0, 225.0)),
    ),
    "tall_block": (
        ((423.0, 330.0, 247.0), (265.0, 330.0, 296.0), (314.0, 330.0, 456.0), (472.0, 330.0, 406.0)),
        ((423.0, 0.0, 247.0), (423.0, 330.0, 247.0), (472.0, 330.0, 406.0), (472.0, 0.0, 406.0)),
        ((472.0, 0.0, 406.0), (472.0, 330.0, 406.0), (314.0, 330.0, 456.0), (314.0, 0.0, 456.0)),
        ((314.0, 0.0, 456.0), (314.0, 330.0, 456.0), (265.0, 330.0, 296.0), (265.0, 0.0, 296.0)),
        ((265.0, 0.0, 296.0), (265.0, 330.0, 296.0), (423.0, 330.0, 247.0), (423.0, 0.0, 247.0)),
    ),
}

#: reflectance spectra, 400-700 nm in 4 nm steps, fraction (0..1)
_CORNELL_WAVELENGTHS_NM = tuple(range(400, 701, 4))
_CORNELL_REFLECTANCE = {
    "white": (
        0.343, 0.445, 0.551, 0.624, 0.665, 0.687, 0.708, 0.723, 0.715, 0.71, 0.745, 0.758,
        0.739, 0.767, 0.777, 0.765, 0.751, 0.745, 0.748, 0.729, 0.745, 0.757, 0.753, 0.75,
        0.746, 0.747, 0.735, 0.732, 0.739, 0.734, 0.725, 0.721, 0.733, 0.725, 0.732, 0.743,
        0.744, 0.748, 0.728, 0.716, 0.733, 0.726, 0.713, 0.74, 0.754, 0.764, 0.752, 0.736,
        0.734, 0.741, 0.74, 0.732, 0.745, 0.755, 0.751, 0.744, 0.731, 0.733, 0.744, 0.731,
        0.712, 0.708, 0.729, 0.73, 0.727, 0.707, 0.703, 0.729, 0.75, 0.76, 0.751, 0.739,
        0.724, 0.73, 0.74, 0.737,
    ),
    "green": (
        0.092, 0.096, 0.098, 0.097, 0.098, 0.095, 0.095, 0.097, 0.095, 0.094, 0.097, 0.098,
        0.096, 0.101, 0.103, 0.104, 0.107, 0.109, 0.112, 0.115, 0.125, 0.14, 0.16, 0.187,
        0.229, 0.285, 0.343, 0.39, 0.435, 0.464, 0.472, 0.476, 0.481, 0.462, 0.447, 0.441,
        0.426, 0.406, 0.373, 0.347, 0.337, 0.314, 0.285, 0.277, 0.266, 0.25, 0.23, 0.207,
        0.186, 0.171, 0.16, 0.148, 0.141, 0.136, 0.13, 0.126, 0.123, 0.121, 0.122, 0.119,
        0.114, 0.115, 0.117, 0.117, 0.118, 0.12, 0.122, 0.128, 0.132, 0.139, 0.144, 0.146,
        0.15, 0.152, 0.157, 0.159,
    ),
    "red": (
        0.04, 0.046, 0.048, 0.053, 0.049, 0.05, 0.053, 0.055, 0.057, 0.056, 0.059, 0.057,
        0.061, 0.061, 0.06, 0.062, 0.062, 0.062, 0.061, 0.062, 0.06, 0.059, 0.057, 0.058,
        0.058, 0.058, 0.056, 0.055, 0.056, 0.059, 0.057, 0.055, 0.059, 0.059, 0.058, 0.059,
        0.061, 0.061, 0.063, 0.063, 0.067, 0.068, 0.072, 0.08, 0.09, 0.099, 0.124, 0.154,
        0.192, 0.255, 0.287, 0.349, 0.402, 0.443, 0.487, 0.513, 0.558, 0.584, 0.62, 0.606,
        0.609, 0.651, 0.612, 0.61, 0.65, 0.638, 0.627, 0.62, 0.63, 0.628, 0.642, 0.639,
        0.657, 0.639, 0.635, 0.642,
    ),
}

#: light emission spectrum (wavelength nm, relative intensity)
_CORNELL_LIGHT_SPECTRUM = ((400, 500, 600, 700), (0.0, 8.0, 15.6, 18.4))

# derived_linear_srgb of cornell_box_data.json (colour-science 0.4.7, CIE 1931 2 degree
# observer, reflectance under D65 -> XYZ -> linear sRGB; light: sum(S cmf) / sum(ybar))
_CORNELL_LINEAR_SRGB_D65 = {
    "white": (0.73626, 0.73673, 0.7377),
    "green": (0.06794, 0.39871, 0.08628),
    "red": (0.49225, 0.04916, 0.05106),
}
_CORNELL_LIGHT_LINEAR_SRGB = (20.72947, 10.86261, 2.7724)
