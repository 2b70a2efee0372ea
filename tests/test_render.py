"""The preview rasterizer against values known independently."""

from __future__ import annotations

import numpy as np
import pytest

from radiosity_usd.render import encode_srgb8, render_arrays
from radiosity_usd.io.usd_view import auto_camera

QUAD = np.array([[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [1.0, 1.0, 0.0], [-1.0, 1.0, 0.0]])
QUAD_TRIS = np.array([[0, 1, 2], [0, 2, 3]], np.int32)


def look_at_z(eye_z=3.0, fov=60.0, aspect=1.0, near=0.1, far=10.0):
    from pxr import Gf

    fr = Gf.Frustum()
    fr.SetPerspective(fov, aspect, near, far)
    view = np.array(Gf.Matrix4d().SetLookAt(Gf.Vec3d(0, 0, eye_z), Gf.Vec3d(0, 0, 0), Gf.Vec3d(0, 1, 0)))
    return view, np.array(fr.ComputeProjectionMatrix())


def test_uniform_quad_has_its_radiance_in_every_covered_pixel():
    view, proj = look_at_z()
    col = np.tile([0.375, 1.25, 3.5], (4, 1))
    img, covered, n = render_arrays(QUAD, QUAD_TRIS, col, view, proj, 64, 64)
    assert n == 2
    # the quad spans tan(x) = 1/3 of the half-height tan(30 deg): about 58 % of the width
    frac = covered.mean()
    expected = (1 / 3 / np.tan(np.radians(30))) ** 2
    assert frac == pytest.approx(expected, rel=0.06)
    assert np.all(img[covered] == np.array([0.375, 1.25, 3.5]))
    assert np.all(img[~covered] == 0)


def test_nearer_surface_wins_the_depth_test():
    view, proj = look_at_z()
    far_quad = QUAD * [1, 1, 1] + [0, 0, -1.0]
    pts = np.concatenate([far_quad, QUAD * 0.5])
    tris = np.concatenate([QUAD_TRIS, QUAD_TRIS + 4])
    col = np.concatenate([np.tile([1.0, 0, 0], (4, 1)), np.tile([0, 1.0, 0], (4, 1))])
    for order in (tris, tris[::-1]):
        img, covered, _ = render_arrays(pts, order, col, view, proj, 48, 48)
        assert np.all(img[24, 24] == [0, 1.0, 0])
        assert np.all(img[24, 4] == 0) or np.all(img[24, 4] == [1.0, 0, 0])


def test_gouraud_interpolation_is_perspective_correct():
    # a quad tilted in depth with a value linear in world x; compare each covered pixel with
    # the value at the world point its centre ray hits (ray-plane intersection)
    pts = np.array([[-1, -1, -2.0], [1, -1, 0.5], [1, 1, 0.5], [-1, 1, -2.0]])
    val = (pts[:, 0] + 1) / 2
    col = np.stack([val, val, val], axis=1)
    view, proj = look_at_z(eye_z=3.0, fov=70.0)
    W = H = 40
    img, covered, _ = render_arrays(pts, QUAD_TRIS, col, view, proj, W, H)
    assert covered.sum() > 200
    inv_vp = np.linalg.inv(view @ proj)
    n = np.cross(pts[1] - pts[0], pts[3] - pts[0])
    for y, x in zip(*np.nonzero(covered)):
        ndc = np.array([(x + 0.5) / W * 2 - 1, 1 - (y + 0.5) / H * 2])
        a = np.array([ndc[0], ndc[1], -1.0, 1.0]) @ inv_vp
        b = np.array([ndc[0], ndc[1], 1.0, 1.0]) @ inv_vp
        a, b = a[:3] / a[3], b[:3] / b[3]
        t = np.dot(pts[0] - a, n) / np.dot(b - a, n)
        hit = a + t * (b - a)
        assert img[y, x, 0] == pytest.approx((hit[0] + 1) / 2, abs=1e-9)


def test_png_encoding_matches_colour_science_srgb():
    import colour

    lin = np.linspace(0, 1.2, 61).reshape(1, -1, 1).repeat(3, axis=2)
    got = encode_srgb8(lin, 1.0)
    expected = np.round(np.clip(colour.cctf_encoding(np.clip(lin, 0, 1), function="sRGB"), 0, 1) * 255).astype(np.uint8)
    assert np.array_equal(got, expected)


def test_auto_camera_frames_everything():
    rng = np.random.default_rng(3)
    pts = rng.uniform(-5, 5, (50, 3)) + [100, 0, -40]
    for up in ("Y", "Z"):
        view, proj = auto_camera(pts, up, 4 / 3)
        clip = np.c_[pts, np.ones(50)] @ view @ proj
        ndc = clip[:, :3] / clip[:, 3:4]
        assert np.all(clip[:, 3] > 0) and np.all(np.abs(ndc) <= 1.0)


def test_wireframe_marks_edges_but_keeps_faces():
    view, proj = look_at_z()
    col = np.tile([1.0, 1.0, 1.0], (4, 1))
    img, covered, _ = render_arrays(QUAD, QUAD_TRIS, col, view, proj, 64, 64, wireframe=True)
    dark = covered & np.all(img == 0, axis=2)
    assert 0.02 < dark.sum() / covered.sum() < 0.4  # the border and the diagonal
    assert np.all(img[covered & ~dark] == 1.0)


def test_render_of_a_baked_stage_writes_exr_radiance_and_png(tmp_path):
    from radiosity_usd import Settings, bake
    from radiosity_usd.io.images import read_image
    from radiosity_usd.render import render
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    baked = tmp_path / "b.usda"
    bake(root / "samples" / "furnace_box.usda", baked, Settings(max_edge=0.25, tolerance=1e-6))
    # from inside the furnace every visible surface has radiance L = 2
    from pxr import Gf, Usd, UsdGeom

    stage = Usd.Stage.Open(str(baked))
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    cam.AddTranslateOp().Set(Gf.Vec3d(0.0, 0.0, 0.0))  # the box spans -0.5..0.5
    cam.CreateClippingRangeAttr(Gf.Vec2f(0.01, 10))
    stage.GetRootLayer().Save()
    res = render(baked, tmp_path / "in.exr", camera="/Cam", width=48, height=48)
    img = read_image(tmp_path / "in.exr")
    assert res.covered.all()
    np.testing.assert_allclose(img[..., :3], 2.0, rtol=6e-3)
    r2 = render(baked, tmp_path / "in.png", camera="/Cam", width=48, height=48)
    png = read_image(tmp_path / "in.png")
    assert png.shape == (48, 48, 3) and r2.exposure == pytest.approx(0.5, rel=6e-3)


def test_single_sided_triangles_are_culled_from_behind():
    view, proj = look_at_z()
    col = np.ones((4, 3))
    cull = np.ones(2, bool)
    _, front, _ = render_arrays(QUAD, QUAD_TRIS, col, view, proj, 32, 32, cull=cull)
    _, back, _ = render_arrays(QUAD, QUAD_TRIS[:, ::-1], col, view, proj, 32, 32, cull=cull)
    _, both, _ = render_arrays(QUAD, QUAD_TRIS[:, ::-1], col, view, proj, 32, 32)
    assert front.sum() > 100 and back.sum() == 0 and both.sum() == front.sum()


def test_cli_render_and_diagnose(tmp_path):
    from pathlib import Path

    from radiosity_usd.cli import main

    root = Path(__file__).resolve().parents[1]
    baked = tmp_path / "b.usda"
    assert main(["bake", str(root / "samples" / "parallel_squares.usda"), "-o", str(baked), "--max-edge", "0.25", "-q"]) == 0
    assert main(["render", str(baked), "-o", str(tmp_path / "r.png"), "--width", "64", "--wireframe"]) == 0
    assert (tmp_path / "r.png").stat().st_size > 0
    assert main(["render", str(baked), "-o", str(tmp_path / "r.txt")]) == 1
    assert main(["diagnose", "cross-section", "--method", "analytic", "hemicube", "--resolution", "12",
                 "--hemicube-resolution", "32", "-o", str(tmp_path / "maps")]) == 0
    assert any(p.suffix == ".png" for p in (tmp_path / "maps").iterdir())


def test_bake_snapshots_show_the_bake_converging(tmp_path):
    from pathlib import Path

    from radiosity_usd.cli import main
    from radiosity_usd.io.images import read_image

    root = Path(__file__).resolve().parents[1]
    snaps = tmp_path / "snaps"
    assert main(["bake", str(root / "samples" / "cornell_box.usda"), "-o", str(tmp_path / "b.usda"), "--max-edge", "0.1",
                 "--tolerance", "0.02", "--snapshots", str(snaps), "--every", "4", "--snapshot-layers", "-q"]) == 0
    pngs = sorted(snaps.glob("shot_*.png"))
    layers = sorted(snaps.glob("shot_*.usda"))
    assert len(pngs) >= 2 and len(layers) == len(pngs)
    # the same exposure throughout: later snapshots hold more light
    first, last = read_image(pngs[0]).mean(), read_image(pngs[-1]).mean()
    assert last > first
