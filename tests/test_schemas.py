"""The codeless schemas (schemas/schema.usda): generation, registration,
RadiositySettings -> settings dict, and RadiosityAPI through read_stage.

Stages are written as .usda text in ``tmp_path`` so each test shows what a
user would author; expected values are the authored numbers worked by hand.
"""

from __future__ import annotations

import dataclasses
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pxr import Usd

import radiosity_usd.io  # noqa: F401  (registers the schemas)
from radiosity_usd.errors import SceneError, SchemaError
from radiosity_usd.io.schema_registry import SCHEMA_DIR, is_registered, register
from radiosity_usd.io.usd_reader import read_stage
from radiosity_usd.io.usd_settings import (
    SETTINGS_ATTRIBUTES,
    allowed_tokens,
    read_stage_settings,
    resolve_settings,
    settings_defaults,
)
from radiosity_usd.scene import FACE_KIND_LIGHT, FACE_KIND_OCCLUDER, FACE_KIND_SURFACE, scene_from_polygons
from radiosity_usd.settings import SOLVER_METHODS, VISIBILITY_METHODS, Settings

ROOT = Path(__file__).resolve().parents[1]
SCHEMA_SOURCE = ROOT / "schemas" / "schema.usda"

#: settings keys that are not (yet) fields of solver.Settings
EXTRA_KEYS = {"flatten"}


def run_gen_schema(source: Path, out_dir: Path, *, validate: bool) -> subprocess.CompletedProcess:
    args = [sys.executable, "-m", "pxr.Usd.usdGenSchema", "-q"] + (["--validate"] if validate else [])
    return subprocess.run(args + [str(source), str(out_dir)], capture_output=True, text=True, timeout=120)


# ---------------------------------------------------------------- generation
def test_committed_generated_files_match_the_schema_source():
    got = run_gen_schema(SCHEMA_SOURCE, SCHEMA_DIR, validate=True)
    assert got.returncode == 0, f"generated schema files drifted; rerun usdGenSchema:\n{got.stdout}\n{got.stderr}"


def test_validate_catches_an_edited_schema(tmp_path):
    # the drift check above can fail: a changed fallback must be reported
    source = tmp_path / "schema.usda"
    text = SCHEMA_SOURCE.read_text()
    assert "double tolerance = 0.001" in text
    source.write_text(text.replace("double tolerance = 0.001", "double tolerance = 0.002"))
    out = tmp_path / "generated"
    shutil.copytree(SCHEMA_DIR, out)
    got = run_gen_schema(source, out, validate=True)
    assert got.returncode != 0
    assert (out / "generatedSchema.usda").read_text() == (SCHEMA_DIR / "generatedSchema.usda").read_text()


def test_generated_plugin_is_a_codeless_resource():
    import json

    text = (SCHEMA_DIR / "plugInfo.json").read_text()
    info = json.loads("".join(line for line in text.splitlines(True) if not line.lstrip().startswith("#")))
    (plugin,) = info["Plugins"]
    assert plugin["Type"] == "resource" and plugin["Name"] == "radiosityUsd"
    assert "LibraryPath" not in plugin
    assert set(plugin["Info"]["Types"]) == {"RadiositySettings", "RadiosityAPI"}
    assert (SCHEMA_DIR / plugin["Root"] / plugin["ResourcePath"] / "generatedSchema.usda").is_file()


# ---------------------------------------------------------------- registration
def test_registry_knows_both_schemas_after_register():
    register()
    register()  # idempotent
    assert is_registered()
    reg = Usd.SchemaRegistry()
    assert reg.IsConcrete("RadiositySettings")
    assert reg.IsAppliedAPISchema("RadiosityAPI")
    assert not reg.IsMultipleApplyAPISchema("RadiosityAPI")


def test_schema_attributes_mirror_solver_settings_and_their_defaults():
    fields = {f.name: f.default for f in dataclasses.fields(Settings)}
    keys = set(SETTINGS_ATTRIBUTES.values())
    assert set(fields) <= keys, f"Settings fields without a RadiositySettings attribute: {set(fields) - keys}"
    assert keys - set(fields) <= EXTRA_KEYS
    defaults = settings_defaults()
    for name, default in fields.items():
        assert defaults[name] == default, name  # None: no schema fallback, derived from the scene
    assert defaults["method"] == "hybrid"
    assert defaults["area_threshold"] is None and defaults["form_factor_threshold"] is None
    assert defaults["flatten"] is False


def test_token_settings_list_the_solver_choices():
    assert allowed_tokens("method") == SOLVER_METHODS
    assert allowed_tokens("visibility") == VISIBILITY_METHODS


def test_stage_defines_settings_prim_and_applies_api_with_fallbacks():
    stage = Usd.Stage.CreateInMemory()
    settings = stage.DefinePrim("/Render/Radiosity", "RadiositySettings")
    assert settings.IsA("RadiositySettings") and settings.IsA(Usd.Typed)
    assert settings.GetAttribute("tolerance").Get() == pytest.approx(1e-3)
    assert settings.GetAttribute("maxShots").Get() == 100_000
    assert settings.GetAttribute("hemicubeResolution").Get() == 128
    assert settings.GetAttribute("visibility").Get() == "rays"
    assert settings.GetAttribute("maxEdge").Get() is None  # no fallback
    assert not settings.GetAttribute("tolerance").HasAuthoredValue()
    mesh = stage.DefinePrim("/World/Floor", "Mesh")
    assert mesh.ApplyAPI("RadiosityAPI") and mesh.HasAPI("RadiosityAPI")
    assert mesh.GetAttribute("radiosity:exclude").Get() is False
    assert mesh.GetAttribute("radiosity:occluderOnly").Get() is False
    assert mesh.GetAttribute("radiosity:emissionScale").Get() == 1.0
    assert mesh.GetAttribute("radiosity:maxEdgeLength").Get() is None
    assert mesh.GetAttribute("radiosity:minElementArea").Get() is None


# ---------------------------------------------------------------- stage settings
def write(tmp_path: Path, body: str, header: str = "", name: str = "scene.usda") -> Path:
    path = tmp_path / name
    path.write_text(f"#usda 1.0\n(\n    metersPerUnit = 1\n    upAxis = \"Z\"\n{header}\n)\n{body}\n")
    return path


def open_stage(path: Path) -> Usd.Stage:
    return Usd.Stage.Open(str(path))


def settings_prim(name: str, *properties: str) -> str:
    body = "\n".join(f"    {p}" for p in properties)
    return f'def RadiositySettings "{name}"\n{{\n{body}\n}}'


def test_read_stage_settings_returns_only_authored_values_in_settings_names(tmp_path):
    path = write(tmp_path, """
def Scope "Render" {
    def RadiositySettings "Radiosity" {
        double tolerance = 0.01
        int maxShots = 50
        token method = "hemicube"
        double maxEdge = 0.25
        bool flatten = true
    }
}""")
    got = read_stage_settings(open_stage(path))
    assert got == {"tolerance": 0.01, "max_shots": 50, "method": "hemicube", "max_edge": 0.25, "flatten": True}
    assert got.prim_path == "/Render/Radiosity"
    assert got.warnings == []
    assert read_stage_settings(str(path)) == got  # a file path works too


def test_stage_without_settings_prim_gives_no_values(tmp_path):
    got = read_stage_settings(open_stage(write(tmp_path, 'def Xform "World" {}')))
    assert got == {} and got.prim_path is None


def test_two_settings_prims_without_a_choice_raise_naming_both(tmp_path):
    path = write(tmp_path, """
""" + settings_prim("A", "int maxShots = 1") + "\n" + settings_prim("B", "int maxShots = 2"))
    with pytest.raises(SchemaError) as e:
        read_stage_settings(open_stage(path))
    msg = str(e.value)
    assert "/A" in msg and "/B" in msg and "radiosity_usd:settingsPrim" in msg and "\n" not in msg


def test_custom_layer_data_chooses_the_settings_prim(tmp_path):
    path = write(
        tmp_path,
        """
""" + settings_prim("A", "int maxShots = 1") + "\n" + settings_prim("B", "int maxShots = 2"),
        header='    customLayerData = { string "radiosity_usd:settingsPrim" = "/B" }',
    )
    got = read_stage_settings(open_stage(path))
    assert got == {"max_shots": 2} and got.prim_path == "/B"


@pytest.mark.parametrize(
    "choice, needle",
    [("/Missing", "not an active prim"), ("/World", "not a RadiositySettings"), ("World", "absolute prim path")],
)
def test_bad_settings_prim_choice_raises_one_line(tmp_path, choice, needle):
    path = write(
        tmp_path,
        'def Xform "World"\n{\n}\n' + settings_prim("S"),
        header=f'    customLayerData = {{ string "radiosity_usd:settingsPrim" = "{choice}" }}',
    )
    with pytest.raises(SchemaError, match=needle) as e:
        read_stage_settings(open_stage(path))
    assert "\n" not in str(e.value)


@pytest.mark.parametrize(
    "authored, attr",
    [
        ("double tolerance = -0.5", "tolerance"),
        ("double tolerance = 1", "tolerance"),
        ('token method = "magic"', "method"),
        ('token visibility = "raster"', "visibility"),
        ("int hemicubeResolution = 127", "hemicubeResolution"),
        ("int maxShots = -1", "maxShots"),
        ("double maxEdge = 0", "maxEdge"),
        ("double creaseAngle = 200", "creaseAngle"),
        ("double formFactorThreshold = 1.5", "formFactorThreshold"),
        ("double areaThreshold = -1", "areaThreshold"),
    ],
)
def test_bad_stage_values_raise_naming_prim_and_attribute(tmp_path, authored, attr):
    path = write(tmp_path, 'def Scope "Render"\n{\n' + settings_prim("S", authored) + "\n}")
    with pytest.raises(SchemaError) as e:
        read_stage_settings(open_stage(path))
    msg = str(e.value)
    assert msg.startswith(f"/Render/S: {attr} must be") and "\n" not in msg


def test_time_sampled_setting_reads_earliest_sample_or_requested_time(tmp_path):
    path = write(tmp_path, settings_prim("S", "int maxShots.timeSamples = { 5: 30, 1: 10 }"))
    stage = open_stage(path)
    assert read_stage_settings(stage) == {"max_shots": 10}
    assert read_stage_settings(stage, time=5) == {"max_shots": 30}


def test_misspelt_setting_is_reported_not_read(tmp_path):
    path = write(tmp_path, settings_prim("S", "custom double tolerence = 0.5"))
    got = read_stage_settings(open_stage(path))
    assert got == {}
    assert len(got.warnings) == 1 and "tolerence" in got.warnings[0] and "/S" in got.warnings[0]


# ---------------------------------------------------------------- resolve_settings
def test_overrides_beat_stage_values_which_beat_defaults(tmp_path):
    path = write(tmp_path, settings_prim("S", "double tolerance = 0.01", "int maxShots = 50"))
    stage_values = read_stage_settings(open_stage(path))
    got = resolve_settings(stage_values, {"tolerance": 0.2, "max_shots": None, "max_edge": 0.5})
    assert got["tolerance"] == 0.2  # override
    assert got["max_shots"] == 50  # None = not given: the stage value stays
    assert got["max_edge"] == 0.5  # override of an unset value
    assert got["crease_angle"] == 20.0 and got["visibility"] == "rays"  # defaults
    assert got["max_subsource_edge"] is None  # derived from the scene later
    assert set(got) == set(SETTINGS_ATTRIBUTES.values())


def test_resolve_with_nothing_gives_the_solver_defaults():
    got = resolve_settings({}, {})
    solver_fields = {k: v for k, v in got.items() if k not in EXTRA_KEYS}
    assert Settings(**solver_fields) == Settings()


@pytest.mark.parametrize(
    "overrides, needle",
    [
        ({"tolerance": -1e-3}, "override tolerance must be in (0, 1)"),
        ({"method": "radiance"}, "override method must be one of hybrid, hemicube, wallace"),
        ({"hemicube_resolution": 7.5}, "override hemicube_resolution must be an integer"),
        ({"max_shots": True}, "override max_shots must be an integer"),
        ({"hemicube_visible_radius": -2}, "override hemicube_visible_radius must be an integer in [-1, 4]"),
        ({"flatten": "yes"}, "override flatten must be a bool"),
        ({"max_edge": float("nan")}, "override max_edge must be finite"),
        ({"max_edgee": 1.0}, "unknown setting"),
    ],
)
def test_bad_overrides_raise_one_line(overrides, needle):
    with pytest.raises(SchemaError) as e:
        resolve_settings({}, overrides)
    assert needle in str(e.value) and "\n" not in str(e.value)


def test_bad_stage_value_in_resolve_names_the_prim(tmp_path):
    stage_values = read_stage_settings(open_stage(write(tmp_path, settings_prim("S", "int maxShots = 3"))))
    stage_values["max_subsource_power"] = 0.0  # e.g. edited by a caller
    with pytest.raises(SchemaError, match=r"^/S: maxSubsourcePower must be in \(0, 1\]"):
        resolve_settings(stage_values, {})


# ---------------------------------------------------------------- RadiosityAPI in read_stage
QUAD = """point3f[] points = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)]
        int[] faceVertexCounts = [4]
        int[] faceVertexIndices = [0, 1, 2, 3]"""


def mesh(name: str, api: str | None = None, extra: str = "", z: float = 0.0) -> str:
    meta = ' (\n    prepend apiSchemas = ["RadiosityAPI"]\n)' if api is not None else ""
    return f"""def Mesh "{name}"{meta} {{
        {QUAD}
        double3 xformOp:translate = (0, 0, {z})
        uniform token[] xformOpOrder = ["xformOp:translate"]
        {api or ""}
        {extra}
    }}"""


def xform(name: str, children: str, api: str | None = None) -> str:
    meta = ' (\n    prepend apiSchemas = ["RadiosityAPI"]\n)' if api is not None else ""
    return f'def Xform "{name}"{meta} {{\n    {api or ""}\n    {children}\n}}'


EMISSIVE_MATERIAL = """def Material "Glow" {
    token outputs:surface.connect = </Glow/Surface.outputs:surface>
    def Shader "Surface" {
        uniform token info:id = "UsdPreviewSurface"
        color3f inputs:diffuseColor = (0.2, 0.4, 0.6)
        color3f inputs:emissiveColor = (1, 2, 3)
        token outputs:surface
    }
}"""
BOUND = 'rel material:binding = </Glow>'


def bound_mesh(name: str, api: str | None = None, z: float = 0.0) -> str:
    schemas = '"MaterialBindingAPI", "RadiosityAPI"' if api is not None else '"MaterialBindingAPI"'
    return f"""def Mesh "{name}" (
    prepend apiSchemas = [{schemas}]
) {{
        {QUAD}
        double3 xformOp:translate = (0, 0, {z})
        uniform token[] xformOpOrder = ["xformOp:translate"]
        {BOUND}
        {api or ""}
    }}"""


def mesh_paths(scene) -> list[str]:
    return [m.prim_path for m in scene.meshes]


def test_exclude_drops_the_prim_and_all_descendant_meshes(tmp_path):
    body = xform(
        "World",
        "\n".join(
            [
                xform(
                    "Group",
                    mesh("A") + "\n" + xform("Sub", mesh("B", api="bool radiosity:exclude = false")),
                    api="bool radiosity:exclude = true",
                ),
                mesh("Gone", api="bool radiosity:exclude = true"),
                mesh("Keep", api="bool radiosity:exclude = false"),
                mesh("Plain"),
            ]
        ),
    )
    scene = read_stage(write(tmp_path, body))
    # /World/Group/Sub/B asks for exclude = false, but an excluded subtree is not read at all
    assert mesh_paths(scene) == ["/World/Keep", "/World/Plain"]
    assert scene.n_faces == 2 and scene.points.shape[0] == 8


def test_exclude_drops_a_light(tmp_path):
    body = """def RectLight "Lamp" (
    prepend apiSchemas = ["RadiosityAPI"]
) {
    bool radiosity:exclude = true
    float inputs:intensity = 3
}
""" + mesh("Floor")
    scene = read_stage(write(tmp_path, body))
    assert scene.lights == [] and not np.any(scene.face_kind == FACE_KIND_LIGHT)


def test_occluder_only_faces_occlude_only_and_skip_materials(tmp_path):
    body = EMISSIVE_MATERIAL + "\n" + bound_mesh("Blocker", api="bool radiosity:occluderOnly = true", z=1) + "\n" + bound_mesh("Floor")
    scene = read_stage(write(tmp_path, body))
    assert mesh_paths(scene) == ["/Blocker", "/Floor"]
    blocker, floor = scene.meshes
    assert blocker.occluder_only and not floor.occluder_only
    assert blocker.material_paths == () and floor.material_paths == ("/Glow",)
    b = slice(blocker.face_start, blocker.face_stop)
    f = slice(floor.face_start, floor.face_stop)
    assert np.all(scene.face_kind[b] == FACE_KIND_OCCLUDER) and np.all(scene.face_kind[f] == FACE_KIND_SURFACE)
    np.testing.assert_array_equal(scene.face_reflectance[b], 0.0)
    np.testing.assert_array_equal(scene.face_emission[b], 0.0)
    np.testing.assert_allclose(scene.face_reflectance[f], [[0.2, 0.4, 0.6]], rtol=1e-6)
    np.testing.assert_allclose(scene.face_emission[f], [[1, 2, 3]])
    # the occluder still has its geometry and triangles (it must be in the BSP tree)
    assert np.count_nonzero(scene.triangle_face == blocker.face_start) == 2
    np.testing.assert_allclose(scene.points[blocker.point_start:blocker.point_stop, 2], 1.0)


def test_occluder_only_is_inherited_and_a_descendant_can_turn_it_off(tmp_path):
    body = xform(
        "Props",
        mesh("Inherits") + "\n" + mesh("Receives", api="bool radiosity:occluderOnly = false"),
        api="bool radiosity:occluderOnly = true",
    ) + "\n" + mesh("Other", api="float radiosity:emissionScale = 2")  # the API applied, occluderOnly not authored
    scene = read_stage(write(tmp_path, body))
    kinds = {m.prim_path: int(scene.face_kind[m.face_start]) for m in scene.meshes}
    assert kinds == {
        "/Props/Inherits": FACE_KIND_OCCLUDER,
        "/Props/Receives": FACE_KIND_SURFACE,
        "/Other": FACE_KIND_SURFACE,
    }


def test_emission_scale_multiplies_mesh_emission(tmp_path):
    body = EMISSIVE_MATERIAL + "\n" + bound_mesh("Panel", api="float radiosity:emissionScale = 2.5") + "\n" + bound_mesh("Same", z=1)
    scene = read_stage(write(tmp_path, body))
    np.testing.assert_allclose(scene.face_emission, [[2.5, 5.0, 7.5], [1.0, 2.0, 3.0]])
    np.testing.assert_allclose(scene.face_reflectance[0], [0.2, 0.4, 0.6], rtol=1e-6)  # reflectance untouched


def test_emission_scale_on_an_ancestor_scales_a_light(tmp_path):
    # RectLight 1 m x 1 m, intensity 4, normalize off: L_e = 4 per channel; scale 0.5 from the parent
    body = xform(
        "Lights",
        'def RectLight "Lamp" {\n float inputs:intensity = 4\n float inputs:width = 1\n float inputs:height = 1\n}',
        api="float radiosity:emissionScale = 0.5",
    ) + "\n" + mesh("Floor")
    scene = read_stage(write(tmp_path, body))
    light = scene.face_kind == FACE_KIND_LIGHT
    assert light.sum() == 1
    np.testing.assert_allclose(scene.face_emission[light], [[2.0, 2.0, 2.0]])


def test_max_edge_and_min_area_are_metres_per_face_nan_where_unset(tmp_path):
    # metersPerUnit 0.01 scales geometry, not these settings (they are metres / m^2 as authored)
    body = xform(
        "Fine",
        mesh("Inherits") + "\n" + mesh("Own", api="double radiosity:maxEdgeLength = 0.05"),
        api="double radiosity:maxEdgeLength = 0.1\n    double radiosity:minElementArea = 0.0004",
    ) + "\n" + mesh("Coarse")
    path = write(tmp_path, body)
    path.write_text(path.read_text().replace("metersPerUnit = 1", "metersPerUnit = 0.01"))
    scene = read_stage(path)
    by = {m.prim_path: m.face_start for m in scene.meshes}
    assert scene.face_max_edge[by["/Fine/Inherits"]] == 0.1
    assert scene.face_max_edge[by["/Fine/Own"]] == 0.05
    assert scene.face_min_area[by["/Fine/Own"]] == 0.0004  # inherited per attribute
    assert math.isnan(scene.face_max_edge[by["/Coarse"]]) and math.isnan(scene.face_min_area[by["/Coarse"]])
    assert scene.face_max_edge.dtype == np.float64 and scene.face_max_edge.shape == (scene.n_faces,)
    np.testing.assert_allclose(scene.points.max(axis=0)[:2], [0.01, 0.01])  # geometry did scale


@pytest.mark.parametrize(
    "authored, attr",
    [
        ("double radiosity:maxEdgeLength = -1", "radiosity:maxEdgeLength"),
        ("double radiosity:minElementArea = 0", "radiosity:minElementArea"),
        ("float radiosity:emissionScale = -2", "radiosity:emissionScale"),
        ("float radiosity:emissionScale = inf", "radiosity:emissionScale"),
    ],
)
def test_bad_api_values_raise_naming_prim_and_attribute(tmp_path, authored, attr):
    scene_path = write(tmp_path, xform("Group", mesh("M"), api=authored))
    with pytest.raises(SchemaError) as e:
        read_stage(scene_path)
    msg = str(e.value)
    assert msg.startswith(f"/Group: {attr} ") and "\n" not in msg


def test_api_attributes_without_the_applied_schema_are_ignored_with_a_warning(tmp_path):
    body = mesh("M", extra="custom bool radiosity:exclude = true\n custom float radiosity:emissionScale = 3")
    scene = read_stage(write(tmp_path, body))
    assert mesh_paths(scene) == ["/M"]
    assert any("/M" in w and "RadiosityAPI is not applied" in w for w in scene.warnings)


# ---------------------------------------------------------------- Scene contract
def test_scene_from_polygons_has_unset_per_face_sizes():
    s = scene_from_polygons([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [[0, 1, 2]])
    assert s.face_max_edge.shape == (1,) and np.isnan(s.face_max_edge).all() and np.isnan(s.face_min_area).all()


@pytest.mark.parametrize(
    "edit, needle",
    [
        (lambda s: s.face_kind.__setitem__(0, 3), "face_kind"),
        (lambda s: s.face_max_edge.__setitem__(0, -1.0), "face_max_edge"),
        (lambda s: s.face_min_area.__setitem__(0, np.inf), "face_min_area"),
        (lambda s: setattr(s, "face_max_edge", np.zeros(2)), "face_max_edge"),
        (lambda s: (s.face_kind.__setitem__(0, FACE_KIND_OCCLUDER), s.face_emission.__setitem__(0, 1.0)), "occluder"),
    ],
)
def test_scene_validate_checks_kinds_and_per_face_sizes(edit, needle):
    s = scene_from_polygons([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [[0, 1, 2]], reflectance=0.0)
    edit(s)
    with pytest.raises(SceneError, match=needle):
        s.validate()


def test_the_readme_plugin_path_lets_plain_usd_find_the_schemas():
    """The README's usdview route: PXR_PLUGINPATH_NAME at the package's schemas folder,
    in a process that never imports radiosity_usd."""
    import os
    import subprocess
    import sys

    import radiosity_usd

    folder = os.path.join(os.path.dirname(radiosity_usd.__file__), "schemas")
    probe = ("from pxr import Usd; r = Usd.SchemaRegistry(); "
             "print(r.FindConcretePrimDefinition('RadiositySettings') is not None, "
             "r.FindAppliedAPIPrimDefinition('RadiosityAPI') is not None)")
    env = {k: v for k, v in os.environ.items() if k != "PXR_PLUGINPATH_NAME"}
    without = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True, check=True)
    assert without.stdout.split() == ["False", "False"]
    with_path = subprocess.run([sys.executable, "-c", probe], env={**env, "PXR_PLUGINPATH_NAME": folder},
                               capture_output=True, text=True, check=True)
    assert with_path.stdout.split() == ["True", "True"]
