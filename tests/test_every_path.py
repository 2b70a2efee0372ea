"""Every method and mesh mode goes through the one progressive loop with the same
surface values: a textured floor comes out textured whichever path bakes it, and a
setting a path does not use is refused in one line, never silently dropped."""

from __future__ import annotations

import math

import numpy as np
import OpenImageIO as oiio
import pytest
from pxr import Sdf, Usd, UsdGeom, UsdLux, UsdShade

from radiosity_usd import Settings
from radiosity_usd.errors import SolverError
from radiosity_usd.io.usd_reader import read_stage
from radiosity_usd.settings import two_level, unused_settings, used_settings
from radiosity_usd.solve import solve

CELLS, PIXELS = 8, 256  # an 8 x 8 checker, 32 pixels a cell: bilinear blending only at the cell edges
DARK, LIGHT = 0.2, 0.8  # linear reflectance of the two cells
LIGHT_HALF, LIGHT_HEIGHT = 0.25, 1.0


def _srgb_encode(x):
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def checker_floor(tmp_path):
    """A 2 x 2 m floor (z = 0, st = (x + 1, y + 1) / 2) with an 8-bit sRGB checker texture,
    under a 0.5 m square RectLight 1 m above its centre."""
    cell = ((np.arange(PIXELS) * CELLS) // PIXELS)
    # image rows run from the top (t = 1) down: cell j from the bottom is row CELLS - 1 - j
    lit = ((CELLS - 1 - cell)[:, None] + cell[None, :]) % 2 == 0
    rho = np.where(lit, LIGHT, DARK)
    img = np.round(_srgb_encode(rho) * 255).astype(np.uint8)
    img = np.repeat(img[:, :, None], 3, axis=2)
    spec = oiio.ImageSpec(PIXELS, PIXELS, 3, oiio.UINT8)
    out = oiio.ImageOutput.create(str(tmp_path / "checker.png"))
    assert out.open(str(tmp_path / "checker.png"), spec)
    assert out.write_image(img)
    out.close()
    stage = Usd.Stage.CreateNew(str(tmp_path / "checker.usda"))
    UsdGeom.SetStageUpAxis(stage, "Z")
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    root = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(root.GetPrim())
    mesh = UsdGeom.Mesh.Define(stage, "/World/Floor")
    mesh.CreatePointsAttr([(-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0)])
    mesh.CreateFaceVertexCountsAttr([4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
    st.Set([(0, 0), (1, 0), (1, 1), (0, 1)])
    mat = UsdShade.Material.Define(stage, "/World/M")
    surf = UsdShade.Shader.Define(stage, "/World/M/Surface")
    surf.CreateIdAttr("UsdPreviewSurface")
    tex = UsdShade.Shader.Define(stage, "/World/M/Tex")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set("checker.png")
    tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("sRGB")
    reader = UsdShade.Shader.Define(stage, "/World/M/St")
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
    surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(tex.ConnectableAPI(), "rgb")
    mat.CreateSurfaceOutput().ConnectToSource(surf.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(mat)
    lux = UsdLux.RectLight.Define(stage, "/World/Light")
    lux.AddTranslateOp().Set((0.0, 0.0, LIGHT_HEIGHT))
    lux.CreateWidthAttr(2 * LIGHT_HALF)
    lux.CreateHeightAttr(2 * LIGHT_HALF)
    lux.CreateIntensityAttr(10.0)
    stage.Save()
    return tmp_path / "checker.usda"


def square_form_factor(p):
    """Lambert's closed form: the unoccluded point-to-polygon form factor from floor
    points ``p`` (n, 3), normal +z, to the light square (independent of the solver)."""
    h = LIGHT_HALF
    corners = np.array([(-h, -h, LIGHT_HEIGHT), (h, -h, LIGHT_HEIGHT), (h, h, LIGHT_HEIGHT), (-h, h, LIGHT_HEIGHT)])
    f = np.zeros(len(p))
    for i in range(4):
        a = corners[i] - p
        b = corners[(i + 1) % 4] - p
        a /= np.linalg.norm(a, axis=1)[:, None]
        b /= np.linalg.norm(b, axis=1)[:, None]
        c = np.cross(a, b)
        gamma = np.arccos(np.clip(np.einsum("ij,ij->i", a, b), -1, 1))
        f += gamma * c[:, 2] / np.linalg.norm(c, axis=1)
    return np.abs(f) / (2 * math.pi)


def white_to_black(sol, margin):
    """Radiance per unit irradiance, mean over vertices well inside light cells over the same
    inside dark cells (``margin``: distance from every cell edge, m)."""
    m = sol.mesh
    p = m.ref_points[m.vertex_point]
    rec = m.vertex_receiver
    u = (p[:, :2] + 1.0) / 2.0 * CELLS  # cell coordinates
    inside = np.all(np.abs(u - np.floor(u) - 0.5) < 0.5 - margin * CELLS / 2.0, axis=1) & rec
    lit = (np.floor(u[:, 0]) + np.floor(u[:, 1])) % 2 == 0
    sel = inside & (np.abs(p[:, 2]) < 1e-9)  # floor vertices only
    per_irradiance = sol.radiosity[sel, 1] / square_form_factor(p[sel])
    a, b = per_irradiance[lit[sel]], per_irradiance[~lit[sel]]
    assert a.size >= 10 and b.size >= 10, (a.size, b.size)
    return float(a.mean() / b.mean())


PATHS = {
    "hybrid uniform": dict(max_edge=0.05),
    "two-level": dict(max_edge=0.03, indirect_max_edge=0.12),
    "adaptive": dict(max_edge=0.1, subdivision="adaptive"),
    "hemicube": dict(max_edge=0.05, method="hemicube", hemicube_resolution=64),
    "wallace": dict(max_edge=0.05, method="wallace"),
}


@pytest.fixture(scope="module")
def checker_scene(tmp_path_factory):
    scene = read_stage(checker_floor(tmp_path_factory.mktemp("checker")))
    assert scene.warnings == []
    return scene


@pytest.mark.parametrize("path", sorted(PATHS))
def test_every_path_bakes_the_texture(checker_scene, path):
    settings = Settings(tolerance=1e-3, **PATHS[path]).resolved(checker_scene)
    assert two_level(settings) == (path == "two-level")
    sol = solve(checker_scene, settings)
    assert sol.stats["shots"] >= 1
    # the element-radiosity hemicube averages a vertex over its elements: keep a whole element away
    ratio = white_to_black(sol, margin=0.06 if path == "hemicube" else 0.02)
    assert ratio == pytest.approx(4.0, abs=0.4), ratio


def test_a_one_colour_floor_gives_a_ratio_of_one(checker_scene):
    """The measure itself can fail: the same floor with one reflectance gives 1, not 4."""
    scene = checker_scene
    saved = scene.face_texture.copy()
    try:
        scene.face_texture[:] = -1
        sol = solve(scene, Settings(max_edge=0.05, method="wallace"))
    finally:
        scene.face_texture[:] = saved
    assert white_to_black(sol, margin=0.02) == pytest.approx(1.0, abs=0.05)


# ------------------------------------------------------------------ settings each path uses
@pytest.mark.parametrize("method, setting, value", [
    ("hemicube", "penumbra", "sampled"),
    ("hemicube", "visibility", "hemicube+rays"),
    ("hemicube", "indirect_max_edge", 1.0),
    ("hemicube", "near_distance", 0.5),
    ("wallace", "penumbra_tolerance", 0.01),
    ("wallace", "hemicube_resolution", 64),
    ("wallace", "form_factor_threshold", 0.1),
])
def test_a_setting_the_method_does_not_use_is_refused_in_one_line(checker_scene, method, setting, value):
    with pytest.raises(SolverError) as info:
        Settings(method=method, **{setting: value}).resolved(checker_scene)
    text = str(info.value)
    assert "\n" not in text and setting in text and method in text


@pytest.mark.parametrize("settings, word", [
    (dict(method="hemicube", subdivision="adaptive"), "subdivision"),
    (dict(method="wallace", subdivision="adaptive"), "subdivision"),
    (dict(subdivision="adaptive", penumbra="off"), "penumbra"),
    (dict(subdivision="adaptive", visibility="hemicube+rays"), "visibility"),
    (dict(subdivision="adaptive", near_distance=0.5), "near_distance"),
    (dict(form_factor_threshold=0.1), "form_factor_threshold"),
])
def test_combinations_a_mode_cannot_honour_are_refused(checker_scene, settings, word):
    with pytest.raises(SolverError, match=word):
        Settings(**settings).resolved(checker_scene)


def test_unused_settings_are_recorded_and_used_ones_are_not():
    hybrid = Settings()
    assert "hemicube_resolution" in unused_settings(hybrid)
    assert "penumbra" not in unused_settings(hybrid)
    hc = Settings(visibility="hemicube+rays")
    assert "hemicube_resolution" in used_settings(hc)
    hemicube = Settings(method="hemicube")
    assert {"penumbra", "visibility", "near_distance"} <= set(unused_settings(hemicube))
    assert "hemicube_resolution" not in unused_settings(hemicube)


def test_resolved_settings_resolve_to_themselves(checker_scene):
    s = Settings(max_edge=0.2).resolved(checker_scene)
    assert s.resolved(checker_scene) is s
    assert Settings(max_edge=0.2).resolved(checker_scene) == s


# ------------------------------------------------------------------ the README's table of settings
README_COLUMNS = {"hybrid, uniform or two-level": dict(), "hybrid, adaptive": dict(subdivision="adaptive"),
                  "hemicube": dict(method="hemicube"), "wallace": dict(method="wallace")}
CONDITIONS = {"visibility": ("auto", "with `hemicube+rays` or `auto`"), "penumbra": ("off", "unless `penumbra` is `off`")}


def settings_table_cell(name: str, base: dict) -> str:
    """What the README says of setting ``name`` in a column: ``used``, ``refused`` or used
    only under a condition, derived from :func:`radiosity_usd.settings.used_settings`."""
    from dataclasses import replace

    s = Settings(**base)
    here = name in used_settings(s)
    for key, (value, text) in CONDITIONS.items():
        if key == "penumbra" and base.get("subdivision") == "adaptive":
            continue  # penumbra off is refused there
        if key in used_settings(s) and (name in used_settings(replace(s, **{key: value}))) != here:
            return text
    return "used" if here else "refused"


def test_the_readme_table_of_settings_is_what_the_code_does():
    from dataclasses import fields
    from pathlib import Path

    text = (Path(__file__).resolve().parent.parent / "README.md").read_text()
    rows = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 1 + len(README_COLUMNS) and cells[0].startswith("`") and cells[0].endswith("`"):
            rows[cells[0].strip("`")] = cells[1:]
    assert set(rows) == {f.name for f in fields(Settings)}, set(rows) ^ {f.name for f in fields(Settings)}
    for name, cells in rows.items():
        want = [settings_table_cell(name, base) for base in README_COLUMNS.values()]
        assert cells == want, (name, cells, want)
