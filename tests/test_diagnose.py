"""Cross-section error maps (thesis Fig. 3.13-3.17) and the images they are written as."""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest

from radiosity_usd.cli import diagnose as cli_diagnose
from radiosity_usd.diagnose import (
    RECEIVER_AREA, CrossSection, cross_section_maps, energy_map, exact_visible_form_factors, obstacle_polygon,
    relative_error, segments_blocked, source_polygon,
)
from radiosity_usd.io.images import colour_scale, read_image, write_exr, write_png
from radiosity_usd.scene import LUMINANCE as LUMA


# ---------------------------------------------------------------- brute force over the source
def brute_energy(p, n, source, obstacle=None, m=400):
    """Midpoint rule over the axis-aligned source rectangle in z = 0: E = dA_j / A_i * int cos cos / (pi s^2) dA,
    a source sample counting only if the segment to p misses the (axis-aligned, horizontal) obstacle."""
    x0, y0 = source[:, 0].min(), source[:, 1].min()
    x1, y1 = source[:, 0].max(), source[:, 1].max()
    xs = x0 + (np.arange(m) + 0.5) / m * (x1 - x0)
    ys = y0 + (np.arange(m) + 0.5) / m * (y1 - y0)
    X, Y = np.meshgrid(xs, ys)
    d = np.stack([X - p[0], Y - p[1], -np.full_like(X, p[2])], -1)
    s2 = np.sum(d * d, -1)
    cos_r = np.maximum(d @ n, 0) / np.sqrt(s2)
    cos_s = p[2] / np.sqrt(s2)
    vis = np.ones_like(X, bool)
    if obstacle is not None:
        h = obstacle[0, 2]
        if p[2] > h:
            t = (p[2] - h) / p[2]
            hx, hy = p[0] + t * d[..., 0], p[1] + t * d[..., 1]
            vis = ~((hx > obstacle[:, 0].min()) & (hx < obstacle[:, 0].max()) & (hy > obstacle[:, 1].min()) & (hy < obstacle[:, 1].max()))
    area = (x1 - x0) * (y1 - y0)
    f = float(np.sum(cos_r * cos_s / (math.pi * s2) * vis) * area / (m * m))
    return f * RECEIVER_AREA / area


@pytest.mark.parametrize("aspect", [1.0, 3.0, 9.0])
def test_analytic_map_equals_the_direct_integral(aspect):
    sec = CrossSection(aspect=aspect, resolution=24)
    e = energy_map(sec, "analytic").ravel()
    src = source_polygon(aspect)
    for i in (0, 37, 150, len(e) - 5):
        assert e[i] == pytest.approx(brute_energy(sec.points[i], sec.normals[i], src), rel=2e-3)


@pytest.mark.parametrize("shift", [0.0, 0.25])
def test_exact_visibility_equals_brute_force_with_shadow_rays(shift):
    src, obs = source_polygon(1.0), obstacle_polygon(shift)
    pts = np.array([[0.0, 0.0, 0.6], [0.3, 0.0, 0.35], [-0.45, 0.0, 0.9], [0.9, 0.0, 0.5], [0.1, 0.0, 0.2]])
    n = -pts / np.linalg.norm(pts, axis=1)[:, None]
    f = exact_visible_form_factors(pts, n, src, obs) * RECEIVER_AREA
    ref = np.array([brute_energy(p, q, src, obs, m=800) for p, q in zip(pts, n)])
    assert f == pytest.approx(ref, rel=5e-3, abs=1e-9)
    assert f[0] < exact_visible_form_factors(pts[:1], n[:1], src)[0] * RECEIVER_AREA  # shadowed
    assert f[4] == pytest.approx(exact_visible_form_factors(pts[4:], n[4:], src)[0] * RECEIVER_AREA)  # below the obstacle


def test_segments_blocked_by_the_obstacle():
    occ = segments_blocked(obstacle_polygon(0.0))
    o = np.zeros((3, 3))
    t = np.array([[0.0, 0.0, 1.0], [2.0, 0.0, 1.0], [0.1, 0.1, 0.2]])
    assert occ(o, t).tolist() == [True, False, False]


def test_hemicube_far_from_a_square_source_agrees_with_analytic():
    # §3.4's guideline: aspect 1:1, normalised distance well above 0.3, resolution 500, no blocking
    sec = CrossSection(aspect=1.0, resolution=40, half_width=4.0, height=4.0)
    ref = energy_map(sec, "analytic").ravel()
    hc = energy_map(sec, "hemicube", resolution=500).ravel()
    d = np.linalg.norm(sec.points, axis=1)
    elev = sec.points[:, 2] / d
    far = (d >= 3.0) & (elev >= 0.5)
    assert far.sum() > 50
    rel = np.abs(hc[far] / ref[far] - 1)
    assert rel.max() < 0.05
    # and it gets worse close to the source (Fig. 3.13)
    near = (d < 0.6) & (elev >= 0.5)
    assert np.abs(hc[near] / ref[near] - 1).max() > 0.2


def test_maps_with_obstacle_show_the_thesis_findings():
    maps = cross_section_maps(aspect=1.0, obstacle=True, resolution=60, disks=9)
    err = {m: np.nanmean(np.abs(e)) for m, e in maps["error"].items()}
    assert err["analytic"] == 0.0
    # §3.3: nine disks do better than light from the centre only
    assert err["wallace"] < err["hemicube"] and err["wong_disk"] < err["hemicube"]
    # the hemicube's shadow is a hard umbra: energy 0 right behind the obstacle
    sec = maps["section"]
    row = np.argmin(np.abs(sec.points[:, 2].reshape(sec.shape)[:, 0] - 0.6))
    col = np.argmin(np.abs(sec.points[:, 0].reshape(sec.shape)[0] - 0.0))
    assert maps["energy"]["hemicube"][row, col] == 0.0 < maps["reference"][row, col]


def test_relative_error_conventions():
    e = relative_error(np.array([1.0, 0.0, 2.0]), np.array([2.0, 0.0, 0.0]))
    assert e[0] == -0.5 and e[1] == 0.0 and np.isnan(e[2])


# ---------------------------------------------------------------- images
def test_exr_round_trip_keeps_raw_floats(tmp_path):
    rng = np.random.default_rng(3)
    data = rng.uniform(1e-9, 1e-4, (7, 11)).astype(np.float32)
    data[2, 3] = np.nan
    write_exr(tmp_path / "a.exr", data, metadata={"radiosity_usd:aspect": 3})
    back = read_image(tmp_path / "a.exr")
    assert back.shape == (7, 11, 1)
    assert np.array_equal(np.isnan(back[..., 0]), np.isnan(data))
    assert np.array_equal(back[..., 0][~np.isnan(data)], data[~np.isnan(data)])


def test_colour_scale_is_monotone_from_blue_to_white():
    c = colour_scale(np.linspace(0, 1, 1001))
    assert np.allclose(c[0], [0, 0, 1]) and np.allclose(c[-1], [1, 1, 1])
    assert np.all(np.diff(c @ LUMA) > 0)
    assert np.allclose(colour_scale(np.array([np.nan]))[0], 0.5)


@pytest.mark.parametrize("use_font", [True, False])
def test_png_has_the_map_and_a_monotone_legend(tmp_path, use_font):
    data = np.outer(np.linspace(1, 2, 40), np.ones(100))
    info = write_png(tmp_path / "m.png", data, 1.0, 2.0, use_font=use_font, legend_width=90)
    img = read_image(tmp_path / "m.png")
    pad, bar = 6, 14
    assert img.shape == (80 + 2 * pad, 100 + 90 + 3 * pad, 3)
    legend = img[pad:pad + 80, 100 + 2 * pad + bar // 2] @ LUMA  # top = highest
    assert np.all(np.diff(legend) <= 1e-6) and legend[0] > 0.99 and legend[-1] < 0.1
    assert info["ticks"][0] == 1.0 and info["ticks"][-1] == 2.0
    # tick labels are drawn (dark pixels to the right of the bar)
    assert (img[:, 100 + 2 * pad + bar + 6:] @ LUMA < 0.5).sum() > 20


def test_cli_cross_section_writes_the_maps(tmp_path):
    p = argparse.ArgumentParser()
    sub = p.add_subparsers(dest="command")
    cli_diagnose.add_parser(sub)
    args = p.parse_args(["diagnose", "cross-section", "--method", "hemicube", "wallace", "--aspect", "3",
                         "--obstacle", "--shift", "0.25", "--resolution", "20", "--disks", "3", "-o", str(tmp_path)])
    assert args.func(args) == 0
    tag = "aspect3_obstacle_shift0.25"
    for name in ("analytic_energy", "hemicube_energy", "hemicube_error", "wallace_energy", "wallace_error"):
        assert (tmp_path / f"{tag}_{name}.exr").exists() and (tmp_path / f"{tag}_{name}.png").exists()
    summary = json.loads((tmp_path / f"{tag}_summary.json").read_text())
    assert set(summary) == {"hemicube", "wallace"}
    bad = p.parse_args(["diagnose", "cross-section", "--resolution", "1", "-o", str(tmp_path)])
    assert cli_diagnose.run(bad) == 1
