"""Textured reflectance (UsdUVTexture over st), textured rect lights, colour spaces,
and surface values (st, normals) carried onto the baked mesh."""

from __future__ import annotations

import numpy as np
import OpenImageIO as oiio
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade

from radiosity_usd import Settings, bake
from radiosity_usd.io.color import convert_color
from radiosity_usd.io.usd_reader import read_stage
from radiosity_usd.io.usd_writer import validate_output
from radiosity_usd.solve import solve

W, H = 8, 4


def write_image(path, pixels, fmt):
    spec = oiio.ImageSpec(pixels.shape[1], pixels.shape[0], pixels.shape[2], fmt)
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec)
    assert out.write_image(pixels)
    out.close()


def gradient(scale=0.8):
    """R rises linearly with s, G with t (st (0, 0) = lower left), B constant."""
    img = np.zeros((H, W, 3), np.float32)
    img[:, :, 0] = scale * (np.arange(W) + 0.5) / W
    img[:, :, 1] = scale * (1 - (np.arange(H)[:, None] + 0.5) / H)
    img[:, :, 2] = 0.3
    return img


def textured_floor(tmp_path, image_name="grad.exr", *, source_color_space=None, wrap="clamp",
                   transform=None, light=True, st_interp="faceVarying", colour_space=None, name="tex.usda"):
    """A 2 x 1 m floor (z = 0, st = (x / 2, y)) whose diffuseColor is a texture, under a RectLight."""
    stage = Usd.Stage.CreateNew(str(tmp_path / name))
    UsdGeom.SetStageUpAxis(stage, "Z")
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    root = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(root.GetPrim())
    if colour_space:
        Usd.ColorSpaceAPI.Apply(root.GetPrim()).CreateColorSpaceNameAttr(colour_space)
    mesh = UsdGeom.Mesh.Define(stage, "/World/Floor")
    mesh.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (2, 0, 0), (2, 1, 0), (1, 1, 0), (0, 1, 0)])
    mesh.CreateFaceVertexCountsAttr([4, 4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 4, 5, 1, 2, 3, 4])
    if st_interp == "faceVarying":
        st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying)
        st.Set([(0, 0), (0.5, 0), (0.5, 1), (0, 1), (0.5, 0), (1, 0), (1, 1), (0.5, 1)])
    else:
        st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
        st.Set([(0, 0), (0.5, 0), (1, 0), (1, 1), (0.5, 1), (0, 1)])
    mesh.CreateNormalsAttr([(0, 0, 1)] * 6)
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    mat = UsdShade.Material.Define(stage, "/World/M")
    surf = UsdShade.Shader.Define(stage, "/World/M/Surface")
    surf.CreateIdAttr("UsdPreviewSurface")
    tex = UsdShade.Shader.Define(stage, "/World/M/Tex")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(image_name)
    tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set(wrap)
    tex.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set(wrap)
    tex.CreateInput("fallback", Sdf.ValueTypeNames.Float4).Set((0.25, 0.5, 0.125, 1.0))
    if source_color_space:
        tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(source_color_space)
    reader = UsdShade.Shader.Define(stage, "/World/M/St")
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
    st_source = reader.ConnectableAPI(), "result"
    if transform is not None:
        xf = UsdShade.Shader.Define(stage, "/World/M/Transform")
        xf.CreateIdAttr("UsdTransform2d")
        xf.CreateInput("in", Sdf.ValueTypeNames.Float2).ConnectToSource(*st_source)
        xf.CreateInput("scale", Sdf.ValueTypeNames.Float2).Set(transform)
        st_source = xf.ConnectableAPI(), "result"
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(*st_source)
    surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(tex.ConnectableAPI(), "rgb")
    mat.CreateSurfaceOutput().ConnectToSource(surf.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(mat)
    if light:
        lux = UsdLux.RectLight.Define(stage, "/World/Light")
        lux.AddTranslateOp().Set((1.0, 0.5, 1.0))
        lux.CreateWidthAttr(0.5)
        lux.CreateHeightAttr(0.5)
        lux.CreateIntensityAttr(10.0)
    stage.Save()
    return tmp_path / name


def vertex_positions(mesh):
    return mesh.ref_points[mesh.vertex_point]


def expected_gradient(p, scale=0.8):
    """The bilinear look-up of gradient() at st = (x / 2, y) with clamp wrapping: linear
    between the first and last texel centres, constant beyond."""
    s = np.clip(p[:, 0] / 2.0, 0.5 / W, 1 - 0.5 / W)
    t = np.clip(p[:, 1], 0.5 / H, 1 - 0.5 / H)
    return np.c_[scale * s, scale * t, np.full(len(p), 0.3)]


@pytest.mark.parametrize("st_interp", ["faceVarying", "vertex"])
def test_vertex_reflectance_is_the_texture_at_the_vertex_st(tmp_path, st_interp):
    write_image(tmp_path / "grad.exr", gradient(), oiio.FLOAT)
    scene = read_stage(textured_floor(tmp_path, st_interp=st_interp))
    assert scene.warnings == []
    assert list(scene.face_texture[:2]) == [0, 0]
    sol = solve(scene, Settings(max_edge=0.2, tolerance=0.5))
    m = sol.mesh
    rec = m.vertex_receiver
    got = m.vertex_reflectance[rec]
    want = expected_gradient(vertex_positions(m)[rec])
    assert np.abs(got - want).max() < 1e-6  # float32 texels
    assert got[:, 0].max() - got[:, 0].min() > 0.6  # the texture varies, so the test can fail


def test_textured_radiosity_scales_with_the_texture(tmp_path):
    """A lone floor under a light receives no interreflection: B = rho(v) H(v), so the
    textured bake divided by its reflectance equals a grey bake divided by grey."""
    write_image(tmp_path / "grad.exr", gradient(), oiio.FLOAT)
    write_image(tmp_path / "grey.exr", np.full((2, 2, 3), 0.5, np.float32), oiio.FLOAT)
    settings = Settings(max_edge=0.2)
    textured = solve(read_stage(textured_floor(tmp_path)), settings)
    grey = solve(read_stage(textured_floor(tmp_path, "grey.exr", name="grey.usda")), settings)
    assert textured.mesh.n_vertices == grey.mesh.n_vertices
    rec = textured.mesh.vertex_receiver
    a = textured.radiosity[rec] / textured.mesh.vertex_reflectance[rec]
    b = grey.radiosity[rec] / 0.5
    assert np.all(b > 0)
    np.testing.assert_allclose(a, b, rtol=1e-9)


def test_srgb_texture_is_decoded_and_raw_passes_through(tmp_path):
    import colour

    levels = np.array([[[10, 128, 250]]], np.uint8)
    write_image(tmp_path / "c.png", np.repeat(np.repeat(levels, 2, 0), 2, 1), oiio.UINT8)
    encoded = levels[0, 0] / 255.0
    for token, want in (
        (None, colour.cctf_decoding(encoded, function="sRGB")),  # auto: 8-bit means sRGB
        ("sRGB", colour.cctf_decoding(encoded, function="sRGB")),
        ("raw", encoded),
    ):
        scene = read_stage(textured_floor(tmp_path, "c.png", source_color_space=token, name=f"{token}.usda"))
        np.testing.assert_allclose(scene.textures[0].image[0, 0], want, atol=1e-6)
        np.testing.assert_allclose(scene.face_reflectance[0], want, atol=1e-6)


def test_missing_texture_falls_back_with_a_warning_naming_the_file(tmp_path):
    scene = read_stage(textured_floor(tmp_path, "nowhere/missing.png"))
    assert any("missing.png" in w for w in scene.warnings), scene.warnings
    assert list(scene.face_texture[:2]) == [-1, -1]
    np.testing.assert_allclose(scene.face_reflectance[0], [0.25, 0.5, 0.125])


def test_transform2d_and_repeat_wrap(tmp_path):
    """UsdTransform2d scale (2, 1) with repeat wrapping: the gradient runs twice across."""
    write_image(tmp_path / "grad.exr", gradient(), oiio.FLOAT)
    scene = read_stage(textured_floor(tmp_path, wrap="repeat", transform=(2.0, 1.0)))
    sol = solve(scene, Settings(max_edge=0.2, tolerance=0.5))
    m = sol.mesh
    p = vertex_positions(m)
    s = (p[:, 0] % 1.0)  # st.s * 2 = x, wrapped
    inner = m.vertex_receiver & (s > 0.5 / W + 1e-9) & (s < 1 - 0.5 / W - 1e-9)
    assert inner.sum() > 10
    np.testing.assert_allclose(m.vertex_reflectance[inner, 0], 0.8 * s[inner], atol=1e-6)


def test_texture_reflectance_over_one_is_an_error_unless_clamped(tmp_path):
    from radiosity_usd.errors import SceneError

    write_image(tmp_path / "hot.exr", np.full((2, 2, 3), 1.5, np.float32), oiio.FLOAT)
    path = textured_floor(tmp_path, "hot.exr")
    with pytest.raises(SceneError, match="hot.exr"):
        read_stage(path)
    scene = read_stage(path, clamp_reflectance=True)
    assert scene.textures[0].image.max() < 1.0


def test_textured_rect_light_averages_its_texture(tmp_path):
    img = np.zeros((2, 4, 3), np.float32)
    img[:, :2] = (1.0, 0.0, 0.0)
    img[:, 2:] = (0.0, 0.0, 1.0)
    write_image(tmp_path / "light.exr", img, oiio.FLOAT)
    stage = Usd.Stage.CreateNew(str(tmp_path / "l.usda"))
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    plain = UsdLux.RectLight.Define(stage, "/Plain")
    textured = UsdLux.RectLight.Define(stage, "/Textured")
    textured.CreateTextureFileAttr().Set(Sdf.AssetPath("light.exr"))
    for light in (plain, textured):
        light.CreateIntensityAttr(4.0)
        light.CreateColorAttr((0.5, 1.0, 1.0))
    stage.Save()
    scene = read_stage(tmp_path / "l.usda")
    e_plain, e_tex = scene.face_emission[0], scene.face_emission[1]
    np.testing.assert_allclose(e_plain, [2.0, 4.0, 4.0])
    np.testing.assert_allclose(e_tex, e_plain * [0.5, 0.0, 0.5])


# ----------------------------------------------------------------------------- colour spaces
def grey_box_stage(tmp_path, *, stage_space=None, attr_space=None, diffuse=(0.2, 0.4, 0.6)):
    stage = Usd.Stage.CreateNew(str(tmp_path / "cs.usda"))
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    root = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(root.GetPrim())
    if stage_space:
        Usd.ColorSpaceAPI.Apply(root.GetPrim()).CreateColorSpaceNameAttr(stage_space)
    mesh = UsdGeom.Mesh.Define(stage, "/World/Floor")
    mesh.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)])
    mesh.CreateFaceVertexCountsAttr([4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    mat = UsdShade.Material.Define(stage, "/World/M")
    surf = UsdShade.Shader.Define(stage, "/World/M/Surface")
    surf.CreateIdAttr("UsdPreviewSurface")
    inp = surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f)
    inp.Set(diffuse)
    if attr_space:
        inp.GetAttr().SetColorSpace(attr_space)
    surf.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).Set((1.0, 1.0, 1.0))
    mat.CreateSurfaceOutput().ConnectToSource(surf.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(mat)
    light = UsdLux.RectLight.Define(stage, "/World/Light")
    light.CreateColorAttr((1.0, 0.5, 0.25))
    light.AddTranslateOp().Set((0.5, 0.5, 1.0))
    stage.Save()
    return tmp_path / "cs.usda"


def gf_convert(rgb, src, dst):
    """OpenUSD's own conversion (Gf.ColorSpace), independent of colour-science."""
    c = Gf.Color(Gf.Vec3f(*map(float, rgb)), Gf.ColorSpace(src))
    return np.array(Gf.Color(c, Gf.ColorSpace(dst)).GetRGB(), np.float64)


def test_default_working_space_is_linear_rec709(tmp_path):
    scene = read_stage(grey_box_stage(tmp_path))
    assert scene.color_space == "lin_rec709_scene"
    np.testing.assert_allclose(scene.face_reflectance[0], [0.2, 0.4, 0.6])


def test_stage_in_acescg_reads_colours_in_acescg(tmp_path):
    """Colours inherit the stage's space: no conversion, and the bake is written in it."""
    path = grey_box_stage(tmp_path, stage_space="lin_ap1_scene")
    scene = read_stage(path)
    assert scene.color_space == "lin_ap1_scene"
    np.testing.assert_allclose(scene.face_reflectance[0], [0.2, 0.4, 0.6])
    out = tmp_path / "out.usda"
    bake(path, out, Settings(max_edge=0.5, tolerance=0.5))
    stage = Usd.Stage.Open(str(out))
    attr = stage.GetPrimAtPath("/World/Floor").GetAttribute("primvars:displayColor")
    assert Usd.ColorSpaceAPI.ComputeColorSpaceName(attr, Usd.ColorSpaceHashCache()) == "lin_ap1_scene"


@pytest.mark.parametrize("attr_space", ["srgb_rec709_scene", "lin_rec709_scene", "lin_rec2020_scene"])
def test_attribute_colour_space_is_converted_into_the_working_space(tmp_path, attr_space):
    path = grey_box_stage(tmp_path, stage_space="lin_ap1_scene", attr_space=attr_space)
    scene = read_stage(path)
    want = gf_convert((0.2, 0.4, 0.6), attr_space, "lin_ap1_scene")
    np.testing.assert_allclose(scene.face_reflectance[0], want, rtol=2e-5)
    # the light's colour has no colour space of its own: it inherits the stage's, unconverted
    assert scene.face_emission[-1][0] / scene.face_emission[-1][1] == pytest.approx(2.0)


def test_convert_color_matches_openusd_for_every_named_space():
    rgb = np.array([0.7, 0.3, 0.1])
    for src in ("lin_rec709_scene", "srgb_rec709_scene", "lin_ap0_scene", "lin_ap1_scene", "g22_rec709_scene",
                "lin_p3d65_scene", "lin_adobergb_scene", "lin_rec2020_scene", "srgb_p3d65_scene"):
        for dst in ("lin_rec709_scene", "lin_ap1_scene"):
            np.testing.assert_allclose(convert_color(rgb, src, dst), gf_convert(rgb, src, dst), rtol=5e-5, atol=1e-7)


def test_blackbody_6500k_light_is_what_colour_science_gives(tmp_path):
    """enableColorTemperature 6500 K: the light's RGB is colour-science's colour of a
    6500 K blackbody (Planck's law integrated with the CIE 1931 2 degree observer),
    normalised to luminance 1 (documented in radiosity_usd/io/color.py), times intensity."""
    import colour

    stage = Usd.Stage.CreateNew(str(tmp_path / "k.usda"))
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    light = UsdLux.RectLight.Define(stage, "/L")
    light.CreateIntensityAttr(3.0)
    light.CreateEnableColorTemperatureAttr(True)
    light.CreateColorTemperatureAttr(6500.0)
    stage.Save()
    scene = read_stage(tmp_path / "k.usda")
    sd = colour.sd_blackbody(6500.0, colour.SpectralShape(360, 830, 1))
    XYZ = colour.sd_to_XYZ(sd, colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"], method="Integration")
    XYZ = XYZ / XYZ[1]
    want = colour.XYZ_to_RGB(XYZ, colour.RGB_COLOURSPACES["ITU-R BT.709"], illuminant=None,
                             chromatic_adaptation_transform=None)
    got = scene.face_emission[0] / 3.0
    np.testing.assert_allclose(got, want, rtol=2e-3)
    luminance = got @ np.array([0.2126, 0.7152, 0.0722])
    assert luminance == pytest.approx(1.0, abs=1e-4)


# ----------------------------------------------------------------------------- carried primvars
def test_st_and_normals_are_carried_onto_the_baked_mesh(tmp_path):
    write_image(tmp_path / "grad.exr", gradient(), oiio.FLOAT)
    src = textured_floor(tmp_path, st_interp="vertex")
    out = tmp_path / "out.usda"
    bake(src, out, Settings(max_edge=0.2, tolerance=0.5))
    stage = Usd.Stage.Open(str(out))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Floor"))
    pts = np.array(mesh.GetPointsAttr().Get())
    idx = np.array(mesh.GetFaceVertexIndicesAttr().Get())
    assert len(pts) > 50
    st = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("st")
    assert st.GetInterpolation() == UsdGeom.Tokens.faceVarying
    np.testing.assert_allclose(np.array(st.Get()), np.c_[pts[idx, 0] / 2, pts[idx, 1]], atol=1e-6)
    normals = np.array(mesh.GetNormalsAttr().Get())
    assert normals.shape == (len(idx), 3)
    np.testing.assert_allclose(normals, np.tile([0.0, 0.0, 1.0], (len(idx), 1)), atol=1e-6)
    assert validate_output(str(out), baseline=str(src)) == []


# ----------------------------------------------------------------------------- frame ranges
def animated_stage(tmp_path):
    """A floor under a light that moves along x over frames 1..3, and a floor that grows
    (its topology after meshing changes from frame to frame)."""
    stage = Usd.Stage.CreateNew(str(tmp_path / "anim.usda"))
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdGeom.SetStageUpAxis(stage, "Z")
    root = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(root.GetPrim())
    floor = UsdGeom.Mesh.Define(stage, "/World/Floor")
    floor.CreatePointsAttr([(0, 0, 0), (2, 0, 0), (2, 1, 0), (0, 1, 0)])
    floor.CreateFaceVertexCountsAttr([4])
    floor.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    grow = UsdGeom.Mesh.Define(stage, "/World/Grow")
    for t, x in ((1, 0.5), (2, 1.0), (3, 1.5)):
        grow.GetPointsAttr().Set([(0, 1.2, 0), (x, 1.2, 0), (x, 1.6, 0), (0, 1.6, 0)], t)
    grow.CreateFaceVertexCountsAttr([4])
    grow.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    light = UsdLux.RectLight.Define(stage, "/World/Light")
    op = light.AddTranslateOp()
    for t, x in ((1, 0.2), (2, 1.0), (3, 1.8)):
        op.Set((x, 0.5, 0.8), t)
    light.CreateWidthAttr(0.4)
    light.CreateHeightAttr(0.4)
    light.CreateIntensityAttr(5.0)
    stage.Save()
    return tmp_path / "anim.usda"


def test_frames_bake_into_time_samples_equal_to_single_frame_bakes(tmp_path):
    from radiosity_usd.api import parse_frames

    assert parse_frames("1:3") == [1.0, 2.0, 3.0]
    assert parse_frames("0:1:0.5") == [0.0, 0.5, 1.0]
    src = animated_stage(tmp_path)
    settings = Settings(max_edge=0.15, tolerance=1e-3)
    out = tmp_path / "frames.usda"
    bake(src, out, settings, frames="1:3")
    assert validate_output(str(out), baseline=str(src)) == []
    stage = Usd.Stage.Open(str(out))
    floor = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Floor"))
    radiance = floor.GetPrim().GetAttribute("primvars:radiosity:radiance")
    assert list(radiance.GetTimeSamples()) == [1.0, 2.0, 3.0]
    grow = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Grow"))
    counts = [len(grow.GetPointsAttr().Get(t)) for t in (1.0, 2.0, 3.0)]
    assert counts[0] < counts[1] < counts[2]  # the topology is time-sampled too
    centroids = []
    for t in (1.0, 2.0, 3.0):
        single = tmp_path / f"single_{t:g}.usda"
        bake(src, single, settings, time_code=t)
        one = Usd.Stage.Open(str(single))
        for path in ("/World/Floor", "/World/Grow"):
            want = np.array(one.GetPrimAtPath(path).GetAttribute("primvars:radiosity:radiance").Get())
            got = np.array(stage.GetPrimAtPath(path).GetAttribute("primvars:radiosity:radiance").Get(t))
            np.testing.assert_allclose(got, want, rtol=1e-12)
        pts = np.array(floor.GetPointsAttr().Get(t))
        lum = np.array(radiance.Get(t)).sum(axis=1)
        centroids.append(float((pts[:, 0] * lum).sum() / lum.sum()))
    assert centroids[0] < centroids[1] < centroids[2]  # the light's pool follows the light
    data = stage.GetRootLayer().customLayerData["radiosity_usd"]
    assert list(data["frames"]) == [1.0, 2.0, 3.0]


def test_frames_and_time_are_exclusive(tmp_path):
    from radiosity_usd.errors import SchemaError

    src = animated_stage(tmp_path)
    with pytest.raises(SchemaError, match="not both"):
        bake(src, tmp_path / "x.usda", Settings(max_edge=0.5), frames="1:2", time_code=1.0)
    for bad in ("3:1", "1", "a:b", "1:2:0"):
        with pytest.raises(SchemaError, match="frames"):
            bake(src, tmp_path / "x.usda", Settings(max_edge=0.5), frames=bad)
    assert not (tmp_path / "x.usda").exists()


def test_cli_frames(tmp_path):
    from radiosity_usd.cli import main

    src = animated_stage(tmp_path)
    out = tmp_path / "cli.usda"
    assert main(["bake", str(src), "-o", str(out), "--frames", "2:3", "--max-edge", "0.3", "-q"]) == 0
    stage = Usd.Stage.Open(str(out))
    attr = stage.GetPrimAtPath("/World/Floor").GetAttribute("primvars:displayColor")
    assert list(attr.GetTimeSamples()) == [2.0, 3.0]
    assert main(["bake", str(src), "-o", str(tmp_path / "bad.usda"), "--frames", "3:2", "-q"]) == 1


def test_a_bake_whose_texture_changed_is_stale(tmp_path, capsys):
    """``check`` and the batch's skipping hash every file the bake read: the layers, the
    textures and the light textures, and compare the tool's version."""
    from radiosity_usd import batch
    from radiosity_usd.cli import main
    from radiosity_usd.io.provenance import check_bake
    from radiosity_usd.io.usd_writer import read_custom_layer_data

    write_image(tmp_path / "grad.exr", gradient(), oiio.FLOAT)
    src = textured_floor(tmp_path)
    out = tmp_path / "baked.usda"
    bake(src, out, Settings(max_edge=0.5, tolerance=0.01))
    rec = read_custom_layer_data(out)["radiosity_usd"]["input"]
    assert rec["file_paths"] == [str((tmp_path / "grad.exr").resolve())]
    assert check_bake(out) == []
    job = batch.Job(index=0, input=str(src), output=str(out), overrides={"max_edge": 0.5, "tolerance": 0.01})
    assert batch.up_to_date(job)[0]
    # same size, other texels: only the texture's bytes changed, not the layer's
    write_image(tmp_path / "grad.exr", gradient(scale=0.7), oiio.FLOAT)
    reasons = check_bake(out)
    assert any("grad.exr has changed" in r for r in reasons), reasons
    assert not any("input layer" in r for r in reasons)
    fresh, why, _ = batch.up_to_date(job)
    assert not fresh and "grad.exr" in why
    capsys.readouterr()
    assert main(["check", str(out)]) == 3
    assert "grad.exr" in capsys.readouterr().out
    (tmp_path / "grad.exr").unlink()
    assert any("grad.exr no longer exists" in r for r in check_bake(out))


def test_a_bake_by_another_version_is_stale(tmp_path, monkeypatch):
    from radiosity_usd.io import provenance

    write_image(tmp_path / "grad.exr", gradient(), oiio.FLOAT)
    out = tmp_path / "baked.usda"
    bake(textured_floor(tmp_path), out, Settings(max_edge=0.5, tolerance=0.01))
    assert provenance.check_bake(out) == []
    monkeypatch.setattr(provenance, "__version__", "99.0")
    assert any("this is 99.0" in r for r in provenance.check_bake(out))
