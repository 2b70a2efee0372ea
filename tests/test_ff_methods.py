"""The chapter 3 form-factor estimators: Fig. 3.6 / 3.7 recomputed, agreement far away, stability where they fail.

The exact disk reference is independent of the package: Stokes' theorem turns
the form factor of a differential area to (the part in front of it of) a disk
into a contour integral, ``F = 1/(2 pi) |∮ N . ((x - p) x dx) / |x - p|^2|``
over the boundary of ``disk ∩ {N . (x - p) >= 0}`` (an arc and, if the
receiver's plane cuts the disk, a chord), integrated numerically with
Gauss-Legendre panels graded towards the point.  It is checked against the
closed form for a parallel offset disk (Siegel & Howell) and a brute-force
area quadrature.  The numbers and the discussion are in docs/form_factor_errors.md.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from radiosity_usd.diagnose import obstacle_polygon, segments_blocked, source_polygon, exact_visible_form_factors
from radiosity_usd.formfactors import (
    FORM_FACTOR_METHODS, analytic, disk_form_factors, disk_samples, point_form_factors, polygon_frame,
)

GL_X, GL_W = np.polynomial.legendre.leggauss(24)


# ---------------------------------------------------------------- exact disk reference
def _graded(f, a, b, c, h0):
    """Integral of f over [a, b] with Gauss-Legendre panels graded geometrically about c."""
    br = {a, b}
    if a < c < b:
        br.add(c)
    h = h0
    while h < b - a:
        br.update(x for x in (c - h, c + h) if a < x < b)
        h *= 2.0
    br = np.array(sorted(br))
    mid, half = (br[:-1] + br[1:]) / 2, (br[1:] - br[:-1]) / 2
    x = (mid[:, None] + half[:, None] * GL_X).ravel()
    return float(np.sum((half[:, None] * GL_W).ravel() * f(x)))


def exact_point_disk(p, n, radius=1.0):
    """F(dA at p with normal n -> disk of ``radius`` at the origin in z = 0, front side +z)."""
    p, n = np.asarray(p, float), np.asarray(n, float)
    if p[2] <= 0:
        return 0.0

    def term(x, dx):
        d = x - p
        return (np.cross(d, dx) @ n) / np.einsum("ij,ij->i", d, d)

    a, c = n[:2], float(n @ p)  # the visible part: a . x >= c on the disk's plane
    la = float(np.linalg.norm(a))
    if la * radius - c <= 0:
        return 0.0
    phi_p = math.atan2(p[1], p[0])
    h0 = max(1e-7, 0.05 * p[2])
    chord = -la * radius - c < 0  # the receiver's plane cuts the disk
    if chord:
        u = a / la
        alpha = math.acos(max(-1.0, min(1.0, c / la / radius)))
        lo = math.atan2(u[1], u[0]) - alpha
        hi = lo + 2 * alpha
    else:
        lo, hi = phi_p - math.pi, phi_p + math.pi
    phi_c = lo + (phi_p - lo) % (2 * math.pi)

    def arc(phi):
        x = np.stack([radius * np.cos(phi), radius * np.sin(phi), 0 * phi], 1)
        dx = np.stack([-radius * np.sin(phi), radius * np.cos(phi), 0 * phi], 1)
        return term(x, dx)

    total = _graded(arc, lo, hi, phi_c, h0)
    if chord:
        A = radius * np.array([math.cos(hi), math.sin(hi), 0.0])
        B = radius * np.array([math.cos(lo), math.sin(lo), 0.0])
        length = float(np.linalg.norm(B - A))
        e = (B - A) / length
        foot = float(np.clip((p - A) @ e, 0, length))
        total += _graded(lambda s: term(A + s[:, None] * e, np.repeat(e[None], s.size, 0)), 0.0, length, foot, h0)
    return abs(total) / (2 * math.pi)


def parallel_offset_disk(h, l, radius):
    """Siegel & Howell: element parallel to a disk of ``radius`` at height h, offset l from the axis."""
    H, R = h / l, radius / l
    Z = 1 + H * H + R * R
    return 0.5 * (1 - (Z - 2 * R * R) / math.sqrt(Z * Z - 4 * R * R))


def brute_point_disk(p, n, radius=1.0, m=600):
    """Midpoint rule in polar coordinates over the disk (cos theta clipped at 0)."""
    rr = (np.arange(m) + 0.5) / m * radius
    ph = (np.arange(2 * m) + 0.5) / (2 * m) * 2 * math.pi
    R, P = np.meshgrid(rr, ph)
    x = np.stack([R * np.cos(P), R * np.sin(P), 0 * R], -1)
    d = x - p
    s2 = np.sum(d * d, -1)
    cos_r = np.maximum(d @ n, 0) / np.sqrt(s2)
    cos_s = p[2] / np.sqrt(s2)
    dA = R * (radius / m) * (2 * math.pi / (2 * m))
    return float(np.sum(cos_r * cos_s / (math.pi * s2) * dA))


@pytest.mark.parametrize("h,l", [(1.0, 0.5), (0.01, 0.99), (0.1, 2.0), (0.5, 1.0)])
def test_reference_matches_siegel_howell_parallel_disk(h, l):
    assert exact_point_disk([l, 0, h], [0, 0, -1]) == pytest.approx(parallel_offset_disk(h, l, 1.0), rel=1e-10)


@pytest.mark.parametrize("p,tilt", [((1.5, 0.3, 0.8), 0.7), ((0.4, 0.0, 0.6), -0.9), ((3.0, 0.0, 0.5), 1.2)])
def test_reference_matches_brute_force_for_tilted_receivers(p, tilt):
    p = np.array(p)
    d = -p / np.linalg.norm(p)
    n = np.cos(tilt) * d + np.sin(tilt) * np.array([0.0, 0.0, 1.0]) * np.sign(tilt) + 0.2 * np.array([0, 1.0, 0])
    n /= np.linalg.norm(n)
    assert exact_point_disk(p, n) == pytest.approx(brute_point_disk(p, n), rel=2e-4)


# ---------------------------------------------------------------- Fig. 3.6 / 3.7
def receiver(theta_k, theta_j, r):
    """Point at distance r from the disk centre, theta_k off the disk normal (Fig. 3.5a / A.1),
    normal turned theta_j from the direction to the centre, in the plane of both, towards the disk's face."""
    p = r * np.array([math.sin(theta_k), 0.0, math.cos(theta_k)])
    to_centre = -p / r
    down = np.array([math.cos(theta_k), 0.0, -math.sin(theta_k)])
    return p, math.cos(theta_j) * to_centre + math.sin(theta_j) * down


def error_table(r, step_deg=1):
    """(avg, max) relative error in % of Eq. 4 and Eq. 6 over theta_k = 0..89, theta_j = 0..45 degrees."""
    pts, nrm, ref = [], [], []
    for tk in range(0, 90, step_deg):
        for tj in range(0, 46, step_deg):
            p, n = receiver(math.radians(tk), math.radians(tj), r)
            pts.append(p), nrm.append(n), ref.append(exact_point_disk(p, n))
    pts, nrm, ref = np.array(pts), np.array(nrm), np.array(ref)
    out = {}
    for name in ("wallace", "wong_disk"):
        f = disk_form_factors(pts, nrm, np.zeros(3), [0, 0, 1.0], math.pi, name)
        rel = 100 * np.abs(f - ref) / ref
        out[name] = (float(rel.mean()), float(rel.max()))
    return out


#: Our recomputation (1 degree steps, normal tilted towards the disk face; see docs/form_factor_errors.md).
OURS = {
    1: {"wallace": (42.61, 99.12), "wong_disk": (14.27, 49.56)},
    5: {"wallace": (4.30, 8.12), "wong_disk": (0.56, 1.96)},
    10: {"wallace": (1.12, 2.10), "wong_disk": (0.14, 0.50)},
}
#: The thesis' Fig. 3.6 / 3.7, for the record (they differ; see the docs).
THESIS = {
    1: {"wallace": (55.38, 99.97), "wong_disk": (32.71, 98.25)},
    5: {"wallace": (5.55, 11.38), "wong_disk": (1.13, 4.0)},
    10: {"wallace": (1.44, 2.96), "wong_disk": (0.28, 1.0)},
}


@pytest.fixture(scope="module")
def tables():
    return {r: error_table(r) for r in (1, 5, 10)}


def test_fig_3_6_and_3_7_recomputed(tables):
    for r, row in OURS.items():
        for name, (avg, mx) in row.items():
            # stated tolerance: 0.01 percentage points (the reference is exact to ~1e-10)
            assert tables[r][name][0] == pytest.approx(avg, abs=0.01), (r, name)
            assert tables[r][name][1] == pytest.approx(mx, abs=0.01), (r, name)


def test_fig_3_6_and_3_7_qualitative_findings(tables):
    for r in (1, 5, 10):
        # Eq. 6 is more accurate than Eq. 4 at every distance, on average and at worst
        assert tables[r]["wong_disk"][0] < tables[r]["wallace"][0]
        assert tables[r]["wong_disk"][1] < tables[r]["wallace"][1]
    for name in ("wallace", "wong_disk"):
        avg = [tables[r][name][0] for r in (1, 5, 10)]
        mx = [tables[r][name][1] for r in (1, 5, 10)]
        assert avg[0] > avg[1] > avg[2] and mx[0] > mx[1] > mx[2]
        # far field: the error falls like (R / r)^2
        assert avg[1] / avg[2] == pytest.approx(4.0, rel=0.1)


def test_eq_4_far_field_error_is_2_sin2_over_r2():
    # Eq. 4 vs exact with the normal at the centre: relative error -> 2 (R/r)^2 sin^2(theta_k)
    for tk in (30, 60, 89):
        p, n = receiver(math.radians(tk), 0.0, 40.0)
        f = disk_form_factors(p[None], n[None], np.zeros(3), [0, 0, 1.0], math.pi, "wallace")[0]
        e = exact_point_disk(p, n)
        assert (e - f) / e == pytest.approx(2 * math.sin(math.radians(tk)) ** 2 / 40.0**2, rel=0.02)


def test_eq_6_is_exact_when_the_normal_points_at_the_centre():
    # the appendix's only approximation drops the e_y, e_z components; with N along e_x they vanish
    for tk in (0, 45, 80):
        for r in (1.5, 5.0):
            p, n = receiver(math.radians(tk), 0.0, r)
            f = disk_form_factors(p[None], n[None], np.zeros(3), [0, 0, 1.0], math.pi, "wong_disk")[0]
            assert f == pytest.approx(exact_point_disk(p, n), rel=1e-9)


# ---------------------------------------------------------------- the registry
SQUARE = source_polygon(1.0)


def facing_centre(pts):
    return -pts / np.linalg.norm(pts, axis=1)[:, None]


def test_registry_names_and_dispatch():
    assert set(FORM_FACTOR_METHODS) == {"analytic", "hemicube", "wallace", "wong_disk"}
    p = np.array([[0.2, 0.1, 1.0]])
    assert point_form_factors(p, facing_centre(p), SQUARE) == analytic(p, facing_centre(p), SQUARE)
    with pytest.raises(ValueError, match="unknown form-factor method"):
        point_form_factors(p, facing_centre(p), SQUARE, method="nope")
    with pytest.raises(ValueError, match="exact visibility"):
        point_form_factors(p, facing_centre(p), SQUARE, method="analytic", occluded=lambda o, t: np.zeros(len(o), bool))
    with pytest.raises(ValueError, match="even"):
        point_form_factors(p, facing_centre(p), SQUARE, method="hemicube", resolution=15)


@pytest.mark.parametrize("poly,disks,count", [(source_polygon(1.0), 9, 9), (source_polygon(3.0), 3, 3), (source_polygon(9.0), 9, 9),
                                              (np.array([[0, 0, 0], [2.0, 0, 0], [0, 1.0, 0]]), 9, 9)])
def test_disk_samples_cover_the_source(poly, disks, count):
    centres, areas = disk_samples(poly, disks)
    _, area, frame = polygon_frame(poly)
    assert centres.shape == (count, 3) and areas.sum() == pytest.approx(area, rel=1e-12)
    # the area-weighted centroid of the disks is the polygon's centroid
    assert np.allclose((centres * areas[:, None]).sum(0) / area, polygon_frame(poly)[0])
    if poly.shape[0] == 4 and disks == 3:
        assert np.allclose(centres[:, 1], 0.0)  # 1:3 with 3 disks: one row along the long side (Fig. 3.9)


def test_one_disk_is_eq_4_and_eq_6_by_hand():
    p = np.array([[0.3, -0.2, 0.7]])
    n = np.array([[0.1, 0.2, -1.0]]) / np.linalg.norm([0.1, 0.2, -1.0])
    d = p[0]
    r = np.linalg.norm(d)
    ck, cj = d[2] / r, -(n[0] @ d) / r
    R2, sk = 1.0 / math.pi, math.sqrt(1 - ck * ck)
    eq4 = ck * cj / (math.pi * r * r + 1.0)
    am, ap = r * r + R2 - 2 * r * math.sqrt(R2) * sk, r * r + R2 + 2 * r * math.sqrt(R2) * sk
    eq6 = ck * cj / (math.pi * r * r + 1.0 - 2 * math.pi * r * math.sqrt(R2) * sk) * math.sqrt(am) / math.sqrt(ap)
    assert FORM_FACTOR_METHODS["wallace"](p, n, SQUARE, disks=1)[0] == pytest.approx(eq4, rel=1e-13)
    assert FORM_FACTOR_METHODS["wong_disk"](p, n, SQUARE, disks=1)[0] == pytest.approx(eq6, rel=1e-13)


def test_hemicube_is_eq_2_when_the_patch_is_resolved():
    # Eq. 2 with a receiver facing the centre: F(dA_j -> A_i) = A_i cos(theta_c) / (pi r^2)
    pts = np.array([[0.0, 0.0, 2.0], [0.8, 0.3, 1.2], [1.5, -0.5, 0.7]])
    f = FORM_FACTOR_METHODS["hemicube"](pts, facing_centre(pts), SQUARE, areas=1e-4, resolution=500)
    r = np.linalg.norm(pts, axis=1)
    assert f == pytest.approx(pts[:, 2] / r / (math.pi * r * r), rel=2e-3)
    # centre coverage aliases (Fig. 3.3): on the axis at distance 2 the 0.01-wide patch covers 2 x 2 pixels
    fc = FORM_FACTOR_METHODS["hemicube"](pts[:1], facing_centre(pts[:1]), SQUARE, areas=1e-4, coverage="centre")
    q = 1 + 2 * (1 / 500) ** 2  # the four pixel centres are at (+-1/500, +-1/500)
    assert fc[0] == pytest.approx(4 * (2 / 500) ** 2 / (math.pi * q * q) / 1e-4, rel=1e-12)


@pytest.mark.parametrize("method", ["hemicube", "wallace", "wong_disk"])
def test_far_away_every_method_agrees_with_analytic(method):
    pts = np.array([[0.0, 0.0, 6.0], [3.0, 1.0, 5.0], [-4.0, 0.0, 4.0]])
    n = facing_centre(pts)
    ref = analytic(pts, n, SQUARE)
    tol = {"hemicube": 0.01, "wallace": 2e-3, "wong_disk": 1e-4}[method]
    assert FORM_FACTOR_METHODS[method](pts, n, SQUARE) == pytest.approx(ref, rel=tol)


def test_results_do_not_depend_on_thread_count():
    numba = pytest.importorskip("numba")
    rng = np.random.default_rng(4)
    pts = rng.uniform([-1, -1, 0.05], [1, 1, 1], (200, 3))
    n = facing_centre(pts)
    saved = numba.get_num_threads()
    try:
        outs = []
        for t in {1, saved}:
            numba.set_num_threads(t)
            outs.append([FORM_FACTOR_METHODS[m](pts, n, SQUARE) for m in ("hemicube", "wallace", "wong_disk")])
        for a, b in zip(outs[0], outs[-1]):
            assert np.array_equal(a, b)
    finally:
        numba.set_num_threads(saved)


# ---------------------------------------------------------------- stability where the methods fail
def _stability_cases():
    rng = np.random.default_rng(7)
    near = np.column_stack([rng.uniform(-0.7, 0.7, 60), rng.uniform(-0.7, 0.7, 60), rng.uniform(1e-4, 0.3, 60)])
    up = rng.normal(size=(60, 3))
    up[:, 2] = -np.abs(up[:, 2])  # normals that look down towards the source
    up /= np.linalg.norm(up, axis=1)[:, None]
    on_plane = np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [0.5, 0.5, 0.0], [0.2, 0.1, 0.0], [1.5, 0.0, 0.0],
                         [0.5, 0.0, 1e-12], [0.2, 0.5, 1e-9], [0.5, 0.5, 1e-7]])
    on_plane_n = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [-0.7, -0.7, 0.0], [0, 0.6, -0.8], [-1.0, 0.0, 0.0],
                           [-0.6, 0.0, -0.8], [0.0, -0.6, -0.8], [0.0, 0.0, -1.0]])
    on_plane_n /= np.linalg.norm(on_plane_n, axis=1)[:, None]
    x = np.linspace(-0.9, 0.9, 19)
    behind = np.column_stack([x, np.zeros_like(x), np.full_like(x, 0.8)])
    return {
        "near (distance < 0.3)": (SQUARE, near, up, None, {}),
        "aspect 1:9": (source_polygon(9.0), near * [2.0, 0.3, 1.0], up, None, {}),
        "on the plane / edge": (SQUARE, on_plane, on_plane_n, None, {}),
        "partial blocking": (SQUARE, behind, facing_centre(behind), obstacle_polygon(0.0), {}),
        "shifted blocking": (SQUARE, behind, facing_centre(behind), obstacle_polygon(0.25), {}),
        "hemicube 16": (SQUARE, near, up, None, {"hemicube": {"resolution": 16}}),
    }


STABILITY = _stability_cases()


@pytest.mark.parametrize("case", list(STABILITY))
@pytest.mark.parametrize("method", sorted(FORM_FACTOR_METHODS))
def test_finite_nonnegative_at_most_one(case, method):
    src, pts, n, obs, opts = STABILITY[case]
    if method == "analytic":
        f = exact_visible_form_factors(pts, n, src, obs)
    else:
        occ = None if obs is None else segments_blocked(obs)
        f = FORM_FACTOR_METHODS[method](pts, n, src, occluded=occ, **opts.get(method, {}))
    assert f.shape == (pts.shape[0],)
    assert np.all(np.isfinite(f)) and np.all(f >= 0.0) and np.all(f <= 1.0)


BOX = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float)
INWARD = [[0, 1, 2, 3], [4, 7, 6, 5], [0, 4, 5, 1], [1, 5, 6, 2], [2, 6, 7, 3], [3, 7, 4, 0]]


def box_receivers(m=8):
    """Element centres, inward normals and areas of the 5 faces other than the floor of the unit box."""
    pts, nrm, area = [], [], []
    s = (np.arange(m) + 0.5) / m
    S, T = [a.ravel()[:, None] for a in np.meshgrid(s, s, indexing="ij")]
    for face in INWARD[1:]:
        p0, p1, p2, p3 = BOX[face]
        pts.append((1 - S) * (1 - T) * p0 + S * (1 - T) * p1 + S * T * p2 + (1 - S) * T * p3)
        n = np.cross(p1 - p0, p3 - p0)
        nrm.append(np.repeat((n / np.linalg.norm(n))[None], m * m, 0))
        area.append(np.full(m * m, 1.0 / (m * m)))
    return np.concatenate(pts), np.concatenate(nrm), np.concatenate(area)


#: Row sums of the floor's form factors in the closed unit box (8 x 8 elements per face) and the bound each must keep.
#: Eq. 6 over-counts next to the source's edges, where the guideline (normalised distance > 0.3) is broken.
ROW_BOUNDS = [
    ("analytic", {}, 1.0 + 1e-9),
    ("hemicube", {"resolution": 500}, 1.0 + 1e-4),
    ("hemicube", {"resolution": 16}, 1.0 + 5e-3),
    ("hemicube", {"resolution": 16, "coverage": "centre"}, 1.0 + 5e-3),
    ("wallace", {"disks": 9}, 1.0),
    ("wallace", {"disks": 1}, 1.0),
    ("wong_disk", {"disks": 9}, 1.09),
    ("wong_disk", {"disks": 144}, 1.025),
]


@pytest.mark.parametrize("method,opts,bound", ROW_BOUNDS)
def test_closed_box_rows_sum_to_at_most_one(method, opts, bound):
    pts, nrm, area = box_receivers()
    if method == "hemicube":
        opts = dict(opts, areas=area)
    f = FORM_FACTOR_METHODS[method](pts, nrm, BOX[INWARD[0]], **opts)
    row = float(np.sum(f * area))  # sum_j F(A_i -> A_j) = sum_j F(dA_j -> A_i) A_j / A_i
    assert row <= bound
    assert row > 0.85 if method != "wallace" or opts["disks"] > 1 else row > 0.6


def test_wong_disk_overshoot_in_the_box_shrinks_with_more_disks():
    pts, nrm, area = box_receivers()
    rows = [float(np.sum(FORM_FACTOR_METHODS["wong_disk"](pts, nrm, BOX[INWARD[0]], disks=d) * area)) for d in (9, 36, 144)]
    assert rows[0] > rows[1] > rows[2] > 1.0
