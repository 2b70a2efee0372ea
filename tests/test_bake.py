"""End to end: USD in, bake, USD out; against analytic answers and invariances."""

from __future__ import annotations

import hashlib
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pxr import Usd, UsdGeom

from radiosity_usd import Settings, bake
from radiosity_usd.cli import main
from radiosity_usd.scenes import samples
from radiosity_usd.io.usd_writer import validate_output

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "samples"


def sha(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def composed_meshes(path):
    stage = Usd.Stage.Open(str(path))
    out = {}
    for prim in Usd.PrimRange(stage.GetPseudoRoot(), Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)):
        if prim.IsA(UsdGeom.Mesh):
            mesh = UsdGeom.Mesh(prim)
            pv = UsdGeom.PrimvarsAPI(prim).GetPrimvar("radiosity:radiance")
            if not pv:
                continue
            out[str(prim.GetPath())] = dict(
                points=np.array(mesh.GetPointsAttr().Get(), float),
                counts=np.array(mesh.GetFaceVertexCountsAttr().Get()),
                indices=np.array(mesh.GetFaceVertexIndicesAttr().Get()),
                radiance=np.array(pv.Get(), float),
                display=np.array(mesh.GetDisplayColorPrimvar().Get(), float),
                interpolation=mesh.GetDisplayColorPrimvar().GetInterpolation(),
                scheme=mesh.GetSubdivisionSchemeAttr().Get(),
            )
    return out


def test_cli_bakes_the_cornell_box_into_a_valid_layer_over_the_input(tmp_path):
    src = tmp_path / "cornell_box.usda"
    shutil.copy(SAMPLES / "cornell_box.usda", src)
    before = sha(src)
    out = tmp_path / "baked.usda"
    rc = main(["bake", str(src), "-o", str(out), "--max-edge", "0.1", "--tolerance", "1e-2", "-q"])
    assert rc == 0
    assert sha(src) == before  # the input is never touched
    assert validate_output(str(out)) == []
    stage = Usd.Stage.Open(str(out))
    layer = stage.GetRootLayer()
    assert layer.subLayerPaths[0].endswith("cornell_box.usda")
    meshes = composed_meshes(out)
    assert len(meshes) == 8
    for path, m in meshes.items():
        assert m["interpolation"] == UsdGeom.Tokens.vertex
        assert m["scheme"] == UsdGeom.Tokens.none
        assert m["radiance"].shape == m["points"].shape == m["display"].shape
        assert np.all(np.isfinite(m["radiance"])) and np.all(m["radiance"] >= 0)
        assert np.all(m["counts"] == 3) and m["indices"].max() < len(m["points"])
    # the light's vertices radiate at least its emission; everything else is lit but dimmer
    lights = [m["radiance"] for p, m in meshes.items() if p.endswith("/light")]
    walls = [m["radiance"] for p, m in meshes.items() if not p.endswith("/light")]
    assert len(lights) == 1
    assert np.all(lights[0] >= np.array([20.73, 10.86, 2.77]) * 0.999)
    assert all(np.median(w[:, 1]) > 0 for w in walls)
    data = layer.customLayerData["radiosity_usd"]
    assert data["stats"]["shots"] > 0 and data["stats"]["residual"] < 1e-2
    assert data["input"]["sha256"] == before


def test_furnace_sample_bakes_to_le_over_one_minus_rho(tmp_path):
    out = tmp_path / "furnace_baked.usdc"
    bake(SAMPLES / "furnace_box.usda", out, Settings(tolerance=1e-5))
    (m,) = composed_meshes(out).values()
    # L = L_e / (1 - rho) = 2 at every vertex
    np.testing.assert_allclose(m["radiance"], 2.0, rtol=5e-3)
    assert validate_output(str(out)) == []


def _blocker_scene(path, **kw):
    return samples.emitter_with_blocker(path, receiver_divisions=6, **kw)


def _rigid(angle_deg=37.0, axis=(1.0, 2.0, 0.5), t=(3.0, -1.5, 7.25), scale=1.0):
    a = np.asarray(axis) / np.linalg.norm(axis)
    th = math.radians(angle_deg)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    R = np.eye(3) + math.sin(th) * K + (1 - math.cos(th)) * K @ K
    M = np.eye(4)
    M[:3, :3] = (R * scale).T  # row-vector convention
    M[3, :3] = t
    return M


@pytest.mark.parametrize(
    "variant",
    [dict(world_transform=_rigid()), dict(meters_per_unit=0.01, world_transform=_rigid(scale=100.0, t=(0, 0, 0)))],
    ids=["rigid-transform", "centimetres"],
)
def test_rigid_transform_and_units_leave_the_bake_unchanged(tmp_path, variant):
    settings = Settings(max_edge=0.25, tolerance=1e-6)
    a = _blocker_scene(tmp_path / "a.usda")
    b = _blocker_scene(tmp_path / "b.usda", **variant)
    ra = bake(a, tmp_path / "a_out.usda", settings)
    rb = bake(b, tmp_path / "b_out.usda", settings)
    assert ra.stats["vertices"] == rb.stats["vertices"] and ra.stats["shots"] == rb.stats["shots"]
    la, lb = ra.solution.radiance, rb.solution.radiance
    scale = np.abs(la).max()
    assert scale > 0
    np.testing.assert_allclose(lb, la, rtol=1e-9, atol=1e-9 * scale)
    # the written local points are the authored ones (in their own units)
    ma, mb = composed_meshes(tmp_path / "a_out.usda"), composed_meshes(tmp_path / "b_out.usda")
    for p in ma:
        np.testing.assert_allclose(mb[p]["radiance"], ma[p]["radiance"], rtol=1e-9, atol=1e-9 * scale)


def test_flatten_writes_a_standalone_stage(tmp_path):
    out = tmp_path / "flat.usda"
    bake(SAMPLES / "parallel_squares.usda", out, Settings(max_edge=0.2, tolerance=1e-6), flatten=True)
    stage = Usd.Stage.Open(str(out))
    layer = stage.GetRootLayer()
    assert list(layer.subLayerPaths) == []
    assert len(composed_meshes(out)) == 2


def test_console_script_runs_and_reports_errors_in_one_line(tmp_path):
    exe = Path(sys.executable).with_name("radiosity-usd")
    if not exe.exists():
        pytest.skip("console script not installed")
    missing = tmp_path / "nope.usda"
    r = subprocess.run([str(exe), "bake", str(missing), "-o", str(tmp_path / "o.usda")], capture_output=True, text=True)
    assert r.returncode == 1
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "nope.usda" in lines[0]
    assert not (tmp_path / "o.usda").exists()


def test_output_equal_to_input_is_refused(tmp_path):
    src = tmp_path / "p.usda"
    shutil.copy(SAMPLES / "parallel_squares.usda", src)
    before = sha(src)
    assert main(["bake", str(src), "-o", str(src), "-q"]) == 1
    assert sha(src) == before


def _double_sided_card(path):
    """A double-sided grey card lit from above by an emitter: only its top side is lit."""
    from pxr import Gf, Sdf, UsdShade

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    for name, z, normal_up, le, ds in (("Card", 0.0, True, 0.0, True), ("Lamp", 1.0, False, 1.0, False)):
        m = UsdGeom.Mesh.Define(stage, f"/World/{name}")
        quad = [(0, 0, z), (1, 0, z), (1, 1, z), (0, 1, z)]
        m.CreatePointsAttr([Gf.Vec3f(*p) for p in quad])
        m.CreateFaceVertexCountsAttr([4])
        m.CreateFaceVertexIndicesAttr([0, 1, 2, 3] if normal_up else [0, 3, 2, 1])
        m.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        m.CreateDoubleSidedAttr(ds)
        mat = UsdShade.Material.Define(stage, f"/World/M{name}")
        sh = UsdShade.Shader.Define(stage, f"/World/M{name}/S")
        sh.CreateIdAttr("UsdPreviewSurface")
        sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0.5, 0.5, 0.5))
        sh.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(le, le, le))
        mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
        UsdShade.MaterialBindingAPI.Apply(m.GetPrim()).Bind(mat)
    stage.SetDefaultPrim(stage.GetPrimAtPath("/World"))
    stage.GetRootLayer().Save()
    return path


def test_double_sided_mesh_is_written_as_two_single_sided_layers(tmp_path):
    src = _double_sided_card(tmp_path / "card.usda")
    out = tmp_path / "card_baked.usda"
    bake(src, out, Settings(max_edge=0.25, tolerance=1e-9))
    assert validate_output(str(out)) == []
    stage = Usd.Stage.Open(str(out))
    card = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Card"))
    assert card.GetDoubleSidedAttr().Get() is False
    pts = np.array(card.GetPointsAttr().Get(), float)
    idx = np.array(card.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3)
    rad = np.array(UsdGeom.PrimvarsAPI(card.GetPrim()).GetPrimvar("radiosity:radiance").Get(), float)
    nz = np.cross(pts[idx[:, 1]] - pts[idx[:, 0]], pts[idx[:, 2]] - pts[idx[:, 0]])[:, 2]
    up, down = idx[nz > 0], idx[nz < 0]
    assert up.shape == down.shape and up.shape[0] > 0
    # top layer: rho * F * E with E = pi; bottom layer: nothing reaches it
    assert np.all(rad[up.ravel(), 0] > 0.05) and np.all(rad[down.ravel()] == 0.0)


def test_rect_light_and_emissive_mesh_light_the_floor_alike(tmp_path):
    # the same light as a UsdLux RectLight or as an emissive quad: the floor sees the same
    settings = Settings(max_edge=0.06, tolerance=1e-2)
    floors = {}
    for light in ("emissive_mesh", "rect_light"):
        src = samples.cornell_box(tmp_path / f"{light}.usda", light=light)
        bake(src, tmp_path / f"{light}_out.usda", settings)
        floors[light] = composed_meshes(tmp_path / f"{light}_out.usda")["/CornellBox/Geometry/floor"]
    a, b = floors["emissive_mesh"], floors["rect_light"]
    assert a["radiance"].shape == b["radiance"].shape
    ma, mb = a["radiance"].mean(axis=0), b["radiance"].mean(axis=0)
    np.testing.assert_allclose(mb, ma, rtol=0.02)
    assert ma[1] > 0.03  # lit (the direct light alone gives about 0.12 at the centre)


def _flat_lamp_stage(path, *, left_handed: bool, mirror: bool):
    """A receiver quad whose front faces the lamp above only when orientation and
    transform are honoured."""
    from pxr import Gf, Sdf, UsdShade

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    rx = UsdGeom.Xform.Define(stage, "/World/R")
    if mirror:
        rx.AddScaleOp().Set(Gf.Vec3f(-1, 1, 1))  # a mirror: flips the front side again
    m = UsdGeom.Mesh.Define(stage, "/World/R/Card")
    m.CreatePointsAttr([Gf.Vec3f(-0.5, 0, 0), Gf.Vec3f(0.5, 0, 0), Gf.Vec3f(0.5, 1, 0), Gf.Vec3f(-0.5, 1, 0)])
    m.CreateFaceVertexCountsAttr([4])
    # front = +z in local space; a mirroring transform keeps the front (normals transform
    # with the inverse transpose), so only the orientation decides the winding
    up_right_handed = [0, 1, 2, 3]
    m.CreateFaceVertexIndicesAttr(up_right_handed[::-1] if left_handed else up_right_handed)
    m.CreateOrientationAttr(UsdGeom.Tokens.leftHanded if left_handed else UsdGeom.Tokens.rightHanded)
    m.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    lamp = UsdGeom.Mesh.Define(stage, "/World/Lamp")
    lamp.CreatePointsAttr([Gf.Vec3f(-0.5, 0, 1), Gf.Vec3f(0.5, 0, 1), Gf.Vec3f(0.5, 1, 1), Gf.Vec3f(-0.5, 1, 1)])
    lamp.CreateFaceVertexCountsAttr([4])
    lamp.CreateFaceVertexIndicesAttr([0, 3, 2, 1])
    lamp.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mat = UsdShade.Material.Define(stage, "/World/LampMat")
    sh = UsdShade.Shader.Define(stage, "/World/LampMat/S")
    sh.CreateIdAttr("UsdPreviewSurface")
    sh.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(1, 1, 1))
    sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0, 0, 0))
    mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(lamp.GetPrim()).Bind(mat)
    stage.GetRootLayer().Save()
    return path


@pytest.mark.parametrize("left_handed,mirror", [(False, False), (True, False), (False, True), (True, True)])
def test_left_handed_and_mirrored_meshes_keep_their_front_side(tmp_path, left_handed, mirror):
    src = _flat_lamp_stage(tmp_path / "s.usda", left_handed=left_handed, mirror=mirror)
    out = tmp_path / "o.usda"
    bake(src, out, Settings(max_edge=0.3, tolerance=1e-9))
    assert validate_output(str(out)) == []
    stage = Usd.Stage.Open(str(out))
    card = UsdGeom.Mesh(stage.GetPrimAtPath("/World/R/Card"))
    assert card.GetOrientationAttr().Get() == (UsdGeom.Tokens.leftHanded if left_handed else UsdGeom.Tokens.rightHanded)
    rad = np.array(UsdGeom.PrimvarsAPI(card.GetPrim()).GetPrimvar("radiosity:radiance").Get(), float)
    assert np.all(rad > 0.05)  # lit: its front faced the lamp
    # the written faces, read with the authored orientation and transform, still face +z
    xf = np.array(UsdGeom.Xformable(card.GetPrim()).ComputeLocalToWorldTransform(Usd.TimeCode.Default()))
    pts = np.array(card.GetPointsAttr().Get(), float)
    w = np.c_[pts, np.ones(len(pts))] @ xf
    idx = np.array(card.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3)
    nz = np.cross(w[idx[:, 1], :3] - w[idx[:, 0], :3], w[idx[:, 2], :3] - w[idx[:, 0], :3])[:, 2]
    if left_handed:
        nz = -nz
    if np.linalg.det(xf[:3, :3]) < 0:
        nz = -nz
    assert np.all(nz > 0)


def test_results_do_not_depend_on_thread_count_or_run(tmp_path):
    script = (
        "import sys, numpy as np\n"
        "from radiosity_usd import Settings, bake\n"
        "r = bake(sys.argv[1], sys.argv[2], Settings(max_edge=0.08, tolerance=1e-4))\n"
        "np.save(sys.argv[3], r.solution.radiance)\n"
    )
    outs = []
    for i, threads in enumerate(("1", "2", "2")):
        npy = tmp_path / f"r{i}.npy"
        env = dict(__import__("os").environ, NUMBA_NUM_THREADS=threads)
        subprocess.run([sys.executable, "-c", script, str(SAMPLES / "emitter_blocker.usda"), str(tmp_path / f"o{i}.usda"), str(npy)],
                       check=True, env=env, capture_output=True)
        outs.append(np.load(npy))
    assert outs[0].shape == outs[1].shape and outs[0].size > 100
    assert np.array_equal(outs[1], outs[2])  # the same input gives bitwise-identical output
    scale = np.abs(outs[0]).max()
    np.testing.assert_allclose(outs[0], outs[1], rtol=1e-9, atol=1e-12 * scale)


def test_sphere_light_over_a_floor_matches_the_sphere_form_factor(tmp_path):
    # a point facing a sphere of radius r whose centre is at distance d on its normal has
    # F = (r / d)^2, so the floor under a SphereLight of radiance L has B = rho pi L (r / d)^2
    from pxr import Gf, UsdLux

    r, d, le, rho = 0.2, 1.5, 4.0, 0.5
    stage = Usd.Stage.CreateNew(str(tmp_path / "s.usda"))
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    floor = UsdGeom.Mesh.Define(stage, "/World/Floor")
    floor.CreatePointsAttr([Gf.Vec3f(-1, -1, 0), Gf.Vec3f(1, -1, 0), Gf.Vec3f(1, 1, 0), Gf.Vec3f(-1, 1, 0)])
    floor.CreateFaceVertexCountsAttr([4])
    floor.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    floor.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    floor.CreateDisplayColorAttr([Gf.Vec3f(rho, rho, rho)])
    s = UsdLux.SphereLight.Define(stage, "/World/Bulb")
    s.CreateRadiusAttr(r)
    s.CreateIntensityAttr(le)
    s.AddTranslateOp().Set(Gf.Vec3d(0, 0, d))
    stage.GetRootLayer().Save()
    res = bake(tmp_path / "s.usda", tmp_path / "o.usda", Settings(max_edge=0.5, tolerance=1e-9))
    m = res.solution.mesh
    pos = m.ref_points[m.vertex_point]
    centre = np.nonzero(m.vertex_receiver & np.all(np.abs(pos[:, :2]) < 1e-12, axis=1))[0]
    assert centre.size == 1
    expected = rho * math.pi * le * (r / d) ** 2
    # the 128-face tessellation has the sphere's area; its silhouette seen from nearby
    # leaves its projected solid angle about 1 % short of the sphere's (reader docstring)
    got = res.solution.radiosity[centre[0], 0]
    assert got == pytest.approx(expected, rel=0.015) and got < expected
