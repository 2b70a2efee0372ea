"""Point-to-polygon form-factor estimators of thesis chapter 3, selectable by name.

Calling convention (every entry of ``FORM_FACTOR_METHODS``)::

    FORM_FACTOR_METHODS[name](points, normals, polygon, *, areas=None, occluded=None, **options)

points : (k, 3) float64, metres
    receiving points (differential areas ``dA_j``).
normals : (k, 3) float64
    their unit normals (the receiving side).
polygon : (n, 3) float64, metres
    the source ``A_i``, planar, 3 <= n < 8.
areas : (k,) float64 or scalar, m^2, optional
    the receiving patch areas ``A_j``; only the hemicube needs them (it
    projects a square patch of that area); default ``1e-4 * A_i`` (§3.2).
occluded : callable, optional
    ``occluded(origins (m, 3), targets (m, 3)) -> (m,) bool``, True where the
    segment is blocked.  The hemicube tests source centre to point (§3.3: the
    whole source is visible if its centre is), the disk methods test each disk
    centre to the point.  ``analytic`` needs exact visibility (the source
    clipped to its visible part, see :func:`radiosity_usd.diagnose.exact_visible_form_factors`)
    and rejects ``occluded``.

Returns (k,) float64: the point form factor ``F(dA_j -> A_i)`` in [0, 1]
(the fraction of the energy leaving ``dA_j`` that reaches ``A_i``).  The
energy a small receiving patch gets from a source of power ``P = B_i A_i``
(§3.2) follows by reciprocity: ``P * F(dA_j -> A_i) * A_j / A_i``
(:func:`received_energy`).

Sides: ``analytic`` keeps its historic behaviour (Baum's formula counts the
polygon whichever way it is wound; the receiver's back half-space is clipped).
The approximate methods treat the source as emitting from its front side only,
the side its winding (right-hand rule) points to, and the receiver as
one-sided.  The approximate methods clamp their result to [0, 1]: their
formulas exceed the physical bound close to the source (see
``docs/form_factor_errors.md``).
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from .geometry import newell_normal

from .kernels.ff_methods import COVER_AREA, COVER_CENTRE, WALLACE, WONG, disk_sum_form_factors, hemicube_form_factors
from .kernels.formfactor import MAX_POLY, point_polygon_form_factors

#: Default hemicube top-face resolution: the §3.4 guideline (>= 500 x 500).
HEMICUBE_RESOLUTION = 500
#: Default number of Wallace / Wong disks per source (Fig. 3.9 uses 3 or 9).
DISKS = 9
#: Default receiving patch area as a fraction of the source area (§3.2: 1e-4 of a unit source).
RECEIVER_AREA_FRACTION = 1e-4


def _check(points, normals, polygon):
    pts = np.ascontiguousarray(np.atleast_2d(points), dtype=np.float64)
    nrm = np.ascontiguousarray(np.atleast_2d(normals), dtype=np.float64)
    poly = np.ascontiguousarray(polygon, dtype=np.float64)
    if poly.ndim != 2 or poly.shape[1] != 3 or not 3 <= poly.shape[0] < MAX_POLY:
        raise ValueError(f"polygon must be (n, 3) with 3 <= n < {MAX_POLY}, got {poly.shape}")
    if pts.shape != nrm.shape or pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError("points and normals must both be (k, 3)")
    return pts, nrm, poly


def analytic(points: np.ndarray, normals: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Baum's analytic formula (thesis Eq. 3), the polygon clipped to each point's front half-space.

    points : (k, 3) float64, metres; normals : (k, 3) float64 unit vectors;
    polygon : (n, 3) float64, a planar convex or non-convex simple polygon, n <= 7.
    Returns (k,) float64 form factors in [0, 1].
    """
    pts, nrm, poly = _check(points, normals, polygon)
    return point_polygon_form_factors(pts, nrm, poly, poly.shape[0])


def polygon_frame(polygon: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """Centroid (3,), area (m^2) and frame (3, 3) rows ``u, v, n`` of a planar polygon.

    ``n`` is the winding normal (Newell's method, right-hand rule); ``u`` runs
    along the first edge.  Raises ValueError for a degenerate polygon.
    """
    poly = np.asarray(polygon, dtype=np.float64)
    newell = newell_normal(poly, normalize=False) / 2.0
    area = float(np.linalg.norm(newell))
    if not area > 0.0:
        raise ValueError("degenerate source polygon (zero area)")
    n = newell / area
    # area centroid by fan triangles
    tri_c = (poly[0] + poly[1:-1] + poly[2:]) / 3.0
    tri_a = np.cross(poly[1:-1] - poly[0], poly[2:] - poly[0]) @ n / 2.0
    centre = (tri_c * tri_a[:, None]).sum(axis=0) / tri_a.sum()
    u = poly[1] - poly[0]
    u = u - (u @ n) * n
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    return centre, area, np.ascontiguousarray(np.stack([u, v, n]))


def _grid(n_disks: int, aspect: float) -> tuple[int, int]:
    """Cells along (first edge, second edge) so that each cell is nearly square (§3.2, Fig. 3.9)."""
    nv = max(1, int(round(math.sqrt(n_disks / aspect))))
    nu = max(1, int(round(n_disks / nv)))
    return nu, nv


def disk_samples(polygon: np.ndarray, disks: int = DISKS) -> tuple[np.ndarray, np.ndarray]:
    """Disk centres (m, 3) and areas (m,) evenly placed on the source, each standing for a square-ish region.

    A quad is cut into ``nu x nv`` bilinear cells with ``nu / nv`` close to its
    aspect ratio and ``nu * nv`` close to ``disks`` (Fig. 3.9: 1:3 with 3 disks
    is 3 x 1, 1:9 with 9 disks is 9 x 1); a triangle into ``m^2`` similar
    triangles; larger polygons are fanned into triangles.  The areas sum to the
    polygon's area.
    """
    if disks < 1:
        raise ValueError(f"disks must be >= 1, got {disks}")
    poly = np.asarray(polygon, dtype=np.float64)
    if poly.shape[0] == 4:
        p0, p1, p2, p3 = poly
        la = 0.5 * (np.linalg.norm(p1 - p0) + np.linalg.norm(p2 - p3))
        lb = 0.5 * (np.linalg.norm(p3 - p0) + np.linalg.norm(p2 - p1))
        nu, nv = _grid(disks, la / lb)
        s = np.linspace(0.0, 1.0, nu + 1)
        t = np.linspace(0.0, 1.0, nv + 1)
        S, T = np.meshgrid(s, t, indexing="ij")
        grid = ((1 - S) * (1 - T))[..., None] * p0 + (S * (1 - T))[..., None] * p1 + (S * T)[..., None] * p2 + ((1 - S) * T)[..., None] * p3
        c00, c10, c11, c01 = grid[:-1, :-1], grid[1:, :-1], grid[1:, 1:], grid[:-1, 1:]
        # each cell is a planar quad: area = |d1 x d2| / 2, centroid from its two triangles
        a1 = np.linalg.norm(np.cross(c10 - c00, c11 - c00), axis=-1) / 2
        a2 = np.linalg.norm(np.cross(c11 - c00, c01 - c00), axis=-1) / 2
        cen = ((c00 + c10 + c11) / 3 * a1[..., None] + (c00 + c11 + c01) / 3 * a2[..., None]) / (a1 + a2)[..., None]
        return cen.reshape(-1, 3).copy(), (a1 + a2).reshape(-1).copy()
    tris = [(poly[0], poly[i], poly[i + 1]) for i in range(1, poly.shape[0] - 1)]
    m = max(1, int(round(math.sqrt(disks / len(tris)))))
    centres, areas = [], []
    for a, b, c in tris:
        e1, e2 = (b - a) / m, (c - a) / m
        tri_area = np.linalg.norm(np.cross(b - a, c - a)) / 2 / (m * m)
        for i in range(m):
            for j in range(m - i):
                base = a + i * e1 + j * e2
                centres.append(base + (e1 + e2) / 3)  # upright small triangle
                areas.append(tri_area)
                if i + j < m - 1:
                    centres.append(base + 2 * (e1 + e2) / 3)  # inverted one
                    areas.append(tri_area)
    return np.array(centres), np.array(areas)


def _visibility(occluded, origins, targets) -> np.ndarray:
    blocked = np.asarray(occluded(origins, targets), dtype=bool).reshape(-1)
    if blocked.shape[0] != origins.shape[0]:
        raise ValueError("occluded() must return one flag per segment")
    return (~blocked).astype(np.uint8)


def _disk_method(formula: int):
    def method(points, normals, polygon, *, areas=None, occluded: Callable | None = None, disks: int = DISKS):
        pts, nrm, poly = _check(points, normals, polygon)
        centres, disk_areas = disk_samples(poly, disks)
        _, _, frame = polygon_frame(poly)
        if occluded is None:
            vis = np.zeros((0, 0), dtype=np.uint8)
        else:
            k, m = pts.shape[0], centres.shape[0]
            origins = np.repeat(centres[None], k, axis=0).reshape(-1, 3)
            targets = np.repeat(pts, m, axis=0)
            vis = _visibility(occluded, origins, targets).reshape(k, m)
        return disk_sum_form_factors(pts, nrm, np.ascontiguousarray(centres), frame[2].copy(), disk_areas, vis, formula)

    return method


wallace = _disk_method(WALLACE)
wallace.__name__ = "wallace"
wallace.__doc__ = """Wallace et al.'s ray-traced disks (thesis Eq. 4 per disk, Eq. 5 summed).

``disks`` disks evenly placed on the source (:func:`disk_samples`), each of
the area of its region: ``F(dA_j -> A_i) = sum_k A_k cos(theta_jk) cos(theta_ik) / (pi r_k^2 + A_k)``.
With ``occluded`` a disk counts only if its centre sees the point.
"""
wong_disk = _disk_method(WONG)
wong_disk.__name__ = "wong_disk"
wong_disk.__doc__ = """Wong's corrected disk formula (thesis Eq. 6, derived in the appendix), summed over disks like Eq. 5.

``F_k = R^2 cos(theta_k) cos(theta_j) / sqrt((r^2 + R^2 - 2 r R sin theta_k)(r^2 + R^2 + 2 r R sin theta_k))``
per disk of radius ``R = sqrt(A_k / pi)``; same options as :func:`wallace`.
"""


def hemicube(points, normals, polygon, *, areas=None, occluded: Callable | None = None,
             resolution: int = HEMICUBE_RESOLUTION, coverage: str = "area"):
    """Cohen & Greenberg's hemicube over the source centre (thesis Eq. 2).

    Each receiving point stands for a square patch of area ``areas`` facing
    along its normal; the patch is projected onto the hemicube (top face
    ``resolution`` x ``resolution`` pixels, sides half as tall) and the delta
    form factors of the pixels whose centres its image covers are summed into
    ``F(A_i -> A_j)``; reciprocity gives ``F(dA_j -> A_i) = F(A_i -> A_j) A_i / A_j``.
    With ``occluded`` the whole source counts only if its centre sees the point (§3.3).

    coverage : ``"area"`` (default) weights each pixel by the covered fraction
    of its square, so a patch smaller than a pixel still gets its share;
    ``"centre"`` counts a pixel only if its centre is covered, as a z-buffer
    does (Fig. 3.3's aliasing: a 1e-4 patch far away covers 0 to 4 pixels).
    """
    pts, nrm, poly = _check(points, normals, polygon)
    if resolution < 2 or resolution % 2:
        raise ValueError(f"hemicube resolution must be an even number >= 2, got {resolution}")
    modes = {"area": COVER_AREA, "centre": COVER_CENTRE}
    if coverage not in modes:
        raise ValueError(f"hemicube coverage must be one of {sorted(modes)}, got {coverage!r}")
    centre, area, frame = polygon_frame(poly)
    if areas is None:
        areas = RECEIVER_AREA_FRACTION * area
    a = np.broadcast_to(np.asarray(areas, dtype=np.float64), (pts.shape[0],))
    if not np.all(a > 0):
        raise ValueError("receiving areas must be > 0")
    half = np.ascontiguousarray(np.sqrt(a) / 2.0)
    if occluded is None:
        vis = np.zeros(0, dtype=np.uint8)
    else:
        vis = _visibility(occluded, np.repeat(centre[None], pts.shape[0], axis=0), pts)
    f = hemicube_form_factors(pts, nrm, half, centre, frame, int(resolution), modes[coverage], vis) * area
    return np.minimum(f, 1.0)


def _analytic_method(points, normals, polygon, *, areas=None, occluded=None):
    """Baum's formula (Eq. 3); see :func:`analytic`.  ``areas`` is ignored."""
    if occluded is not None:
        raise ValueError("analytic needs exact visibility: clip the source to its visible part "
                         "(radiosity_usd.diagnose.exact_visible_form_factors) instead of passing occluded")
    return analytic(points, normals, polygon)


FORM_FACTOR_METHODS: dict[str, Callable[..., np.ndarray]] = {
    "analytic": _analytic_method,
    "hemicube": hemicube,
    "wallace": wallace,
    "wong_disk": wong_disk,
}
"""The chapter 3 estimators by name, all with the calling convention of this module's docstring."""


def point_form_factors(points, normals, polygon, method: str = "analytic", **kwargs) -> np.ndarray:
    """``F(dA_j -> A_i)`` by the estimator ``method`` (a key of :data:`FORM_FACTOR_METHODS`)."""
    try:
        fn = FORM_FACTOR_METHODS[method]
    except KeyError:
        raise ValueError(f"unknown form-factor method {method!r}; choose one of {sorted(FORM_FACTOR_METHODS)}") from None
    return fn(points, normals, polygon, **kwargs)


def disk_form_factors(points, normals, centre, disk_normal, area: float, formula: str = "wallace") -> np.ndarray:
    """``F(dA_j -> disk)`` of one disk by Eq. 4 (``"wallace"``) or Eq. 6 (``"wong_disk"``).

    points, normals : (k, 3); centre, disk_normal : (3,); area : m^2.
    Clamped to [0, 1] like the methods.  Used for the Fig. 3.6 / 3.7 error tables.
    """
    pts = np.ascontiguousarray(np.atleast_2d(points), dtype=np.float64)
    nrm = np.ascontiguousarray(np.atleast_2d(normals), dtype=np.float64)
    code = {"wallace": WALLACE, "wong_disk": WONG}[formula]
    c = np.ascontiguousarray(np.reshape(centre, (1, 3)), dtype=np.float64)
    dn = np.asarray(disk_normal, dtype=np.float64)
    dn = np.ascontiguousarray(dn / np.linalg.norm(dn))
    return disk_sum_form_factors(pts, nrm, c, dn, np.array([float(area)]), np.zeros((0, 0), np.uint8), code)


def received_energy(form_factor, receiver_area, source_area, power: float = 1.0):
    """Energy reaching a small patch (§3.2): ``P * F(dA_j -> A_i) * A_j / A_i`` (W for P in W)."""
    return power * np.asarray(form_factor) * receiver_area / source_area
