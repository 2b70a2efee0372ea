"""Per-vertex comparison of two bakes of the same scene (or a bake and a reference).

The reference may be another baked USD file, or per-point values in JSON
(``{"/prim/path": [[r, g, b], ...], ...}``) or NPZ (one array per prim path).
Relative errors are per vertex on luminance, ``|a - b| / max(|b|, floor)``, with
``floor`` a small fraction of the reference's mean luminance so unlit vertices
do not divide by zero.  Colour differences are CIE ΔE2000 (colour-science) of
both bakes exposed alike (the reference's 99th-percentile luminance to white),
clipped to [0, 1], as linear Rec.709 -> XYZ -> CIE Lab (D65).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import RadiosityError
from .scene import LUMINANCE

#: relative-error floor as a fraction of the reference's mean luminance
RELATIVE_FLOOR = 1e-3


@dataclass
class Comparison:
    vertices: int
    prims: int
    mean_relative_error: float
    max_relative_error: float
    mean_delta_e2000: float
    p95_delta_e2000: float
    per_vertex_relative: dict  # prim path -> (n,) relative errors

    def summary(self) -> dict:
        return {k: getattr(self, k) for k in ("vertices", "prims", "mean_relative_error", "max_relative_error",
                                               "mean_delta_e2000", "p95_delta_e2000")}


def load_values(path) -> dict:
    """Per-prim (n, 3) values from a baked USD file, a JSON or an NPZ file."""
    p = Path(os.fspath(path))
    if not p.is_file():
        raise RadiosityError(f"cannot read {p}: no such file")
    ext = p.suffix.lower()
    if ext == ".json":
        try:
            data = json.loads(p.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise RadiosityError(f"{p}: not valid JSON ({e})") from None
        return {k: np.asarray(v, np.float64).reshape(-1, 3) for k, v in data.items()}
    if ext == ".npz":
        with np.load(p) as z:
            return {k: np.asarray(z[k], np.float64).reshape(-1, 3) for k in z.files}
    from .io.usd_view import open_stage, read_radiance_by_prim

    return read_radiance_by_prim(open_stage(p))


def delta_e2000(a_lin: np.ndarray, b_lin: np.ndarray) -> np.ndarray:
    """CIE ΔE2000 between two arrays of display-range linear Rec.709 colours (n, 3)."""
    from .io.color import _colour

    colour = _colour()
    cs = colour.RGB_COLOURSPACES["ITU-R BT.709"]
    wp = cs.whitepoint

    def lab(x):
        xyz = colour.RGB_to_XYZ(np.clip(x, 0, 1), cs, apply_cctf_decoding=False)
        return colour.XYZ_to_Lab(xyz, wp)

    return np.asarray(colour.delta_E(lab(a_lin), lab(b_lin), method="CIE 2000"), np.float64)


def compare(a, b) -> Comparison:
    """Compare bake ``a`` against reference ``b`` (paths or ``{prim: (n, 3)}`` dicts)."""
    va = a if isinstance(a, dict) else load_values(a)
    vb = b if isinstance(b, dict) else load_values(b)
    common = sorted(set(va) & set(vb))
    if not common:
        raise RadiosityError("the two inputs share no mesh prim with radiance values")
    for k in common:
        if va[k].shape != vb[k].shape:
            raise RadiosityError(f"{k}: {va[k].shape[0]} vertices against {vb[k].shape[0]}; not bakes of the same mesh")
    A = np.concatenate([va[k] for k in common])
    B = np.concatenate([vb[k] for k in common])
    la, lb = A @ LUMINANCE, B @ LUMINANCE
    floor = max(RELATIVE_FLOOR * float(np.mean(np.abs(lb))), 1e-300)
    rel = np.abs(la - lb) / np.maximum(np.abs(lb), floor)
    top = float(np.percentile(lb, 99)) if lb.size else 1.0
    scale = 1.0 / top if top > 0 else 1.0
    de = delta_e2000(A * scale, B * scale)
    per, k0 = {}, 0
    for k in common:
        n = va[k].shape[0]
        per[k] = rel[k0 : k0 + n]
        k0 += n
    return Comparison(
        vertices=int(A.shape[0]),
        prims=len(common),
        mean_relative_error=float(rel.mean()),
        max_relative_error=float(rel.max()),
        mean_delta_e2000=float(de.mean()),
        p95_delta_e2000=float(np.percentile(de, 95)),
        per_vertex_relative=per,
    )


def write_error_map(baked, comparison: Comparison, output, *, camera: str | None = None, width: int = 480,
                    height: int | None = None, hi: float | None = None) -> dict:
    """Render ``baked``'s geometry coloured by each vertex's relative error (PNG with a
    colour scale and legend, blue = 0, white = ``hi``; EXR with the raw values)."""
    from .io import images
    from .io.usd_view import auto_camera, camera_aspect, camera_matrices, first_camera, open_stage, read_view_meshes
    from .render import render_arrays

    stage = open_stage(baked)
    meshes = read_view_meshes(stage)
    err = np.full(meshes.points.shape[0], np.nan)
    for path, s, e in meshes.prim_ranges:
        if path in comparison.per_vertex_relative and comparison.per_vertex_relative[path].shape[0] == e - s:
            err[s:e] = comparison.per_vertex_relative[path]
    cam = camera if camera is not None else (first_camera(stage) or "auto")
    if height is None:
        height = int(round(width / camera_aspect(stage, cam))) if cam != "auto" else int(round(width * 0.75))
    aspect = width / height
    view, proj = auto_camera(meshes.points, meshes.up_axis, aspect) if cam == "auto" else camera_matrices(stage, cam, aspect)
    cols = np.stack([np.nan_to_num(err, nan=-1.0)] * 3, axis=1)
    img, covered, _ = render_arrays(meshes.points, meshes.triangles, cols, view, proj, width, height,
                                    cull=~meshes.double_sided)
    values = np.where(covered & (img[..., 0] >= 0), img[..., 0], np.nan)
    out = Path(os.fspath(output))
    if out.suffix.lower() == ".exr":
        images.write_exr(out, values.astype(np.float32))
        return {"lo": 0.0, "hi": float(np.nanmax(values)) if np.isfinite(values).any() else 0.0}
    top = hi if hi is not None else max(float(np.nanpercentile(values, 99)) if np.isfinite(values).any() else 0.0, 1e-6)
    return images.write_png(out, values, 0.0, top, title="relative error per vertex")
