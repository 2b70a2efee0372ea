"""Point-to-polygon form-factor estimators, selectable by name.

``FORM_FACTOR_METHODS[name](points, normals, polygon)`` returns the form factor
``F(dA_j -> A_i)`` from each receiving point (k, 3) with unit normal (k, 3) to
the polygon (n, 3), all in metres.  Visibility is not part of a form factor:
callers multiply by their own visibility term.
"""

from __future__ import annotations

import numpy as np

from .kernels.formfactor import MAX_POLY, point_polygon_form_factors


def analytic(points: np.ndarray, normals: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Baum's analytic formula (thesis Eq. 3), the polygon clipped to each point's front half-space.

    points : (k, 3) float64, metres; normals : (k, 3) float64 unit vectors;
    polygon : (n, 3) float64, a planar convex or non-convex simple polygon, n <= 7.
    Returns (k,) float64 form factors in [0, 1].
    """
    pts = np.ascontiguousarray(np.atleast_2d(points), dtype=np.float64)
    nrm = np.ascontiguousarray(np.atleast_2d(normals), dtype=np.float64)
    poly = np.ascontiguousarray(polygon, dtype=np.float64)
    if poly.ndim != 2 or poly.shape[1] != 3 or not 3 <= poly.shape[0] < MAX_POLY:
        raise ValueError(f"polygon must be (n, 3) with 3 <= n < {MAX_POLY}, got {poly.shape}")
    if pts.shape != nrm.shape or pts.shape[1] != 3:
        raise ValueError("points and normals must both be (k, 3)")
    return point_polygon_form_factors(pts, nrm, poly, poly.shape[0])


FORM_FACTOR_METHODS = {"analytic": analytic}
