"""The output as a USD citizen: the radiosityBake variant set, display colours, provenance, check."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import numpy as np
from pxr import Usd, UsdGeom, UsdShade

from radiosity_usd import Settings, bake
from radiosity_usd.cli import main
from radiosity_usd.io.usd_writer import validate_output

ROOT = Path(__file__).resolve().parents[1]
CORPUS = (ROOT.parent / "shared" / "usd-corpus").resolve()


def _bake_cornell(tmp_path):
    src = tmp_path / "cornell_box.usda"
    shutil.copy(ROOT / "samples" / "cornell_box.usda", src)
    out = tmp_path / "baked.usda"
    res = bake(src, out, Settings(max_edge=0.1, tolerance=1e-2))
    return src, out, res


def test_variant_set_switches_between_unlit_bake_and_original_materials(tmp_path):
    src, out, _ = _bake_cornell(tmp_path)
    assert validate_output(str(out)) == []
    stage = Usd.Stage.Open(str(out))
    root = stage.GetDefaultPrim()
    vset = root.GetVariantSets().GetVariantSet("radiosityBake")
    assert set(vset.GetVariantNames()) == {"baked", "original"} and vset.GetVariantSelection() == "baked"
    meshes = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    original = Usd.Stage.Open(str(src))
    for p in meshes:
        mat, _ = UsdShade.MaterialBindingAPI(p).ComputeBoundMaterial()
        assert mat.GetPath().name == "UnlitMaterial"
        src_surface = mat.ComputeSurfaceSource()[0]
        assert src_surface.GetIdAttr().Get() == "UsdPreviewSurface"
        assert tuple(src_surface.GetInput("diffuseColor").Get()) == (0, 0, 0)
        conn = src_surface.GetInput("emissiveColor").GetConnectedSources()[0][0]
        reader = UsdShade.Shader(conn.source.GetPrim())
        assert reader.GetIdAttr().Get() == "UsdPrimvarReader_float3"
        assert reader.GetInput("varname").Get() == "displayColor"
    vset.SetVariantSelection("original")
    for p in meshes:
        mat, _ = UsdShade.MaterialBindingAPI(p).ComputeBoundMaterial()
        want, _ = UsdShade.MaterialBindingAPI(original.GetPrimAtPath(p.GetPath())).ComputeBoundMaterial()
        assert mat.GetPath() == want.GetPath()
        # the baked geometry is outside the variant: still there
        assert UsdGeom.PrimvarsAPI(p).GetPrimvar("radiosity:radiance").HasValue()


def test_display_color_is_the_exposed_radiance_clipped_to_one(tmp_path):
    _, out, res = _bake_cornell(tmp_path)
    stage = Usd.Stage.Open(str(out))
    exposure = stage.GetRootLayer().customLayerData["radiosity_usd"]["display"]["exposure"]
    assert exposure > 0
    for p in stage.Traverse():
        if not p.IsA(UsdGeom.Mesh):
            continue
        api = UsdGeom.PrimvarsAPI(p)
        rad = np.array(api.GetPrimvar("radiosity:radiance").Get(), float)
        disp = np.array(api.GetPrimvar("displayColor").Get(), float)
        assert np.all(np.isfinite(disp)) and disp.min() >= 0 and disp.max() <= 1
        np.testing.assert_allclose(disp, np.clip(rad * exposure, 0, 1), rtol=1e-6, atol=1e-7)


def test_provenance_lists_input_layers_and_check_tells_when_stale(tmp_path, capsys):
    src, out, _ = _bake_cornell(tmp_path)
    stage = Usd.Stage.Open(str(out))
    data = stage.GetRootLayer().customLayerData["radiosity_usd"]
    paths = list(data["input"]["layer_paths"])
    assert paths == [str(src.resolve())]
    assert list(data["input"]["layer_sha256"]) == [hashlib.sha256(src.read_bytes()).hexdigest()]
    assert len(data["settings_sha256"]) == 64
    assert main(["check", str(out)]) == 0
    src.write_text(src.read_text().replace("0.737", "0.700", 1))
    capsys.readouterr()
    assert main(["check", str(out)]) == 3
    assert "has changed" in capsys.readouterr().out


def test_provenance_follows_sublayers_and_references(tmp_path):
    entry = CORPUS / "usdwg/full_assets/Vehicles/USD_Mini_Car_Kit/assets/vehicles/vehicleVariants.usda"
    if not entry.exists():
        import pytest

        pytest.skip("usd-corpus not present")
    out = tmp_path / "v.usda"
    bake(entry, out, Settings(tolerance=0.5, max_shots=1))
    stage = Usd.Stage.Open(str(out))
    data = stage.GetRootLayer().customLayerData["radiosity_usd"]
    paths = list(data["input"]["layer_paths"])
    assert len(paths) > 5 and str(entry) in paths
    assert main(["check", str(out)]) == 0


def _with_settings(tmp_path, body: str, name="s.usda"):
    """The parallel-squares sample sublayered under a layer holding a RadiositySettings prim."""
    src = tmp_path / name
    src.write_text(
        "#usda 1.0\n(\n    subLayers = [@" + str(ROOT / "samples" / "parallel_squares.usda") + "@]\n"
        '    metersPerUnit = 1\n    upAxis = "Z"\n    defaultPrim = "World"\n)\n\n'
        'def RadiositySettings "BakeSettings"\n{\n' + body + "\n}\n"
    )
    return src


def test_stage_settings_are_used_and_command_line_flags_win(tmp_path):
    src = _with_settings(tmp_path, "    double maxEdge = 0.2\n    double tolerance = 0.01")
    out = tmp_path / "o.usda"
    assert main(["bake", str(src), "-o", str(out), "-q"]) == 0
    stage = Usd.Stage.Open(str(out))
    data = stage.GetRootLayer().customLayerData["radiosity_usd"]
    assert data["settings"]["max_edge"] == 0.2 and data["settings"]["tolerance"] == 0.01
    assert data["settings_prim"] == "/BakeSettings"
    out2 = tmp_path / "o2.usda"
    assert main(["bake", str(src), "-o", str(out2), "--max-edge", "0.5", "-q"]) == 0
    stage2 = Usd.Stage.Open(str(out2))
    d2 = stage2.GetRootLayer().customLayerData["radiosity_usd"]
    assert d2["settings"]["max_edge"] == 0.5 and d2["settings"]["tolerance"] == 0.01
    assert d2["stats"]["vertices"] < data["stats"]["vertices"]


def test_bad_stage_setting_is_one_clear_line(tmp_path, capsys):
    src = _with_settings(tmp_path, "    double tolerance = -1")
    assert main(["bake", str(src), "-o", str(tmp_path / "o.usda"), "-q"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "/BakeSettings" in err[0] and "tolerance" in err[0]


def test_occluder_only_mesh_casts_a_shadow_but_is_not_baked(tmp_path):
    from radiosity_usd.scenes import samples

    base = samples.emitter_with_blocker(tmp_path / "b.usda", receiver_divisions=6)
    src = tmp_path / "occ.usda"
    src.write_text(
        "#usda 1.0\n(\n    subLayers = [@" + str(base) + "@]\n    metersPerUnit = 1\n    upAxis = \"Z\"\n"
        '    defaultPrim = "World"\n)\n\nover "World"\n{\n    over "Blocker" (prepend apiSchemas = ["RadiosityAPI"])\n'
        "    {\n        bool radiosity:occluderOnly = true\n    }\n}\n"
    )
    settings = Settings(max_edge=0.25, tolerance=1e-6)
    with_blocker = bake(base, tmp_path / "a.usda", settings)
    occ = bake(src, tmp_path / "o.usda", settings)
    stage = Usd.Stage.Open(str(tmp_path / "o.usda"))
    blocker = stage.GetPrimAtPath("/World/Blocker")
    assert not UsdGeom.PrimvarsAPI(blocker).GetPrimvar("radiosity:radiance").HasValue()
    stage_a = Usd.Stage.Open(str(tmp_path / "a.usda"))
    rec_a = np.array(UsdGeom.PrimvarsAPI(stage_a.GetPrimAtPath("/World/Receiver")).GetPrimvar("radiosity:radiance").Get())
    rec_o = np.array(UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/World/Receiver")).GetPrimvar("radiosity:radiance").Get())
    # the blocker is black, so as an occluder only it shades the receiver exactly as before
    np.testing.assert_allclose(rec_o, rec_a, rtol=1e-9, atol=1e-12)
    assert occ.stats["vertices"] < with_blocker.stats["vertices"]
