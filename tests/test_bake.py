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
from radiosity_usd.io import samples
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
