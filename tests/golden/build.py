"""Regenerate the golden files: small inputs beside the bakes they are expected to give.

    python tests/golden/build.py

Run it only when a change to the output is intended, and review the diff of the
``expected.usda`` files: ``tests/test_golden.py`` compares fresh bakes with them
structurally (prims, types, schemas, variant sets, properties, metadata) and
numerically (within tolerance), and checks the physics of the values
independently of the files (analytic irradiance, texture scaling).
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent.parent))

from pxr import Sdf, Usd, UsdGeom, UsdLux, UsdShade  # noqa: E402

#: per case: the settings of the bake (Settings field names)
CASES = {
    "parallel_squares": {"max_edge": 0.25, "tolerance": 1e-4},
    "textured_floor": {"max_edge": 0.25, "tolerance": 1e-3},
    "instanced_subsets": {"max_edge": 0.3, "tolerance": 1e-3},
}


def _material(stage, path, diffuse=None, emissive=None, texture=None):
    mat = UsdShade.Material.Define(stage, path)
    surf = UsdShade.Shader.Define(stage, f"{path}/Surface")
    surf.CreateIdAttr("UsdPreviewSurface")
    if texture is not None:
        tex = UsdShade.Shader.Define(stage, f"{path}/Texture")
        tex.CreateIdAttr("UsdUVTexture")
        tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(texture)
        tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("sRGB")
        st = UsdShade.Shader.Define(stage, f"{path}/St")
        st.CreateIdAttr("UsdPrimvarReader_float2")
        st.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
        tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(st.ConnectableAPI(), "result")
        tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
        surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(tex.ConnectableAPI(), "rgb")
    elif diffuse is not None:
        surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(diffuse)
    if emissive is not None:
        surf.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).Set(emissive)
    mat.CreateSurfaceOutput().ConnectToSource(surf.ConnectableAPI(), "surface")
    return mat


def _quad(stage, path, corners, material=None):
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(corners)
    mesh.CreateFaceVertexCountsAttr([4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    mesh.CreateSubdivisionSchemeAttr("none")
    if material is not None:
        UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)
    return mesh


def _new_stage(path):
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, "Z")
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    root = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(root.GetPrim())
    return stage


def build_parallel_squares(d: Path):
    """A unit emitter (L_e = 1) facing down at z = 1 over a black unit receiver at z = 0."""
    stage = _new_stage(d / "input.usda")
    black = _material(stage, "/World/Looks/Black", diffuse=(0.0, 0.0, 0.0))
    light = _material(stage, "/World/Looks/Light", diffuse=(0.0, 0.0, 0.0), emissive=(1.0, 1.0, 1.0))
    _quad(stage, "/World/Receiver", [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)], black)
    _quad(stage, "/World/Emitter", [(0, 0, 1), (0, 1, 1), (1, 1, 1), (1, 0, 1)], light)
    stage.Save()


def build_textured_floor(d: Path):
    """A grey-ramp textured floor (sRGB PNG, faceVarying st) under a RectLight."""
    import OpenImageIO as oiio

    W, H = 4, 2
    px = np.zeros((H, W, 3), np.uint8)
    px[:, :, :] = (np.arange(W) * 60 + 30)[None, :, None]
    spec = oiio.ImageSpec(W, H, 3, oiio.UINT8)
    out = oiio.ImageOutput.create(str(d / "ramp.png"))
    out.open(str(d / "ramp.png"), spec)
    out.write_image(px)
    out.close()
    stage = _new_stage(d / "input.usda")
    mat = _material(stage, "/World/Looks/Ramp", texture="ramp.png")
    floor = _quad(stage, "/World/Floor", [(0, 0, 0), (2, 0, 0), (2, 1, 0), (0, 1, 0)], mat)
    st = UsdGeom.PrimvarsAPI(floor).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying)
    st.Set([(0, 0), (1, 0), (1, 1), (0, 1)])
    lux = UsdLux.RectLight.Define(stage, "/World/Light")
    lux.AddTranslateOp().Set((1.0, 0.5, 1.0))
    lux.CreateWidthAttr(0.5)
    lux.CreateHeightAttr(0.5)
    lux.CreateIntensityAttr(20.0)
    stage.Save()


def build_instanced_subsets(d: Path):
    """Two instances of a prototype tile whose two faces carry GeomSubset materials,
    under an emissive ceiling."""
    stage = _new_stage(d / "input.usda")
    red = _material(stage, "/World/Looks/Red", diffuse=(0.6, 0.1, 0.1))
    blue = _material(stage, "/World/Looks/Blue", diffuse=(0.1, 0.1, 0.6))
    light = _material(stage, "/World/Looks/Light", diffuse=(0.0, 0.0, 0.0), emissive=(2.0, 2.0, 2.0))
    proto = UsdGeom.Xform.Define(stage, "/Prototypes/Tile")
    proto.GetPrim().SetSpecifier(Sdf.SpecifierClass)
    mesh = UsdGeom.Mesh.Define(stage, "/Prototypes/Tile/Mesh")
    mesh.CreatePointsAttr([(0, 0, 0), (0.5, 0, 0), (1, 0, 0), (1, 1, 0), (0.5, 1, 0), (0, 1, 0)])
    mesh.CreateFaceVertexCountsAttr([4, 4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 4, 5, 1, 2, 3, 4])
    mesh.CreateSubdivisionSchemeAttr("none")
    binding = UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim())
    for name, faces, mat in (("left", [0], red), ("right", [1], blue)):
        subset = binding.CreateMaterialBindSubset(name, faces, UsdGeom.Tokens.face)
        UsdShade.MaterialBindingAPI.Apply(subset.GetPrim()).Bind(mat)
    binding.SetMaterialBindSubsetsFamilyType(UsdGeom.Tokens.partition)
    for i, x in enumerate((0.0, 1.5)):
        inst = UsdGeom.Xform.Define(stage, f"/World/Tile{i}")
        inst.AddTranslateOp().Set((x, 0.0, 0.0))
        inst.GetPrim().GetInherits().AddInherit("/Prototypes/Tile")
        inst.GetPrim().SetInstanceable(True)
    _quad(stage, "/World/Ceiling", [(0, 0, 1.2), (0, 1, 1.2), (2.5, 1, 1.2), (2.5, 0, 1.2)], light)
    stage.Save()


def build(case: str, directory: Path | None = None) -> Path:
    """Write the case's input (and its files) into ``directory`` (default tests/golden/CASE)."""
    d = directory or HERE / case
    if d.exists() and directory is None:
        shutil.rmtree(d)
    d.mkdir(parents=True, exist_ok=True)
    globals()[f"build_{case}"](d)
    (d / "settings.json").write_text(json.dumps(CASES[case], indent=1, sort_keys=True) + "\n")
    return d


def main() -> None:
    from radiosity_usd import Settings, bake

    for case, settings in CASES.items():
        d = build(case)
        bake(d / "input.usda", d / "expected.usda", Settings(**settings))
        print(f"wrote {d.relative_to(HERE.parent.parent)}")


if __name__ == "__main__":
    main()
