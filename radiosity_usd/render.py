"""Preview renders of baked stages: Gouraud-shaded vertex radiance, optional wireframe.

``render(baked, output)`` draws every visible mesh that carries
``primvars:radiosity:radiance`` (falling back to ``displayColor``) from a USD
camera or an automatic framing, with a software rasterizer (z-buffer,
perspective-correct Gouraud interpolation; thesis §6.4 shows the solution the
same way).  EXR output keeps the linear radiance (W sr^-1 m^-2); PNG output is
exposed, clipped to [0, 1] and sRGB-encoded with colour-science.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import OutputError
from .kernels.raster import draw_wireframe, rasterize
from .scene import LUMINANCE

#: luminance weights of linear Rec.709

#: automatic exposure puts this percentile of the covered pixels' luminance at display white
AUTO_EXPOSURE_PERCENTILE = 99.0


@dataclass
class RenderResult:
    image: np.ndarray  # (H, W, 3) float64 linear radiance
    covered: np.ndarray  # (H, W) bool, pixels a surface covers
    exposure: float  # display value = exposure * radiance (before encoding)
    triangles: int
    camera: str  # camera prim path or "auto"


def render_arrays(points, triangles, colors, view, projection, width, height, *, wireframe=False,
                  wire_color=(0.0, 0.0, 0.0), cull=None) -> tuple[np.ndarray, np.ndarray, int]:
    """Rasterize world ``points`` (N, 3) with vertex ``colors`` (N, 3) through
    row-vector ``view`` and ``projection`` matrices into an (H, W, 3) image.
    ``cull`` (T,) bool: triangles drawn from their front (right-hand rule) only;
    default: every triangle is drawn from both sides."""
    if width < 1 or height < 1:
        raise ValueError("image size must be at least 1 x 1")
    P = np.c_[np.asarray(points, np.float64), np.ones(len(points))]
    clip = np.ascontiguousarray(P @ np.asarray(view, np.float64) @ np.asarray(projection, np.float64))
    image = np.zeros((height, width, 3))
    depth = np.zeros((height, width))
    tris = np.ascontiguousarray(triangles, dtype=np.int32)
    cull = np.zeros(tris.shape[0], np.bool_) if cull is None else np.ascontiguousarray(cull, dtype=np.bool_)
    n = rasterize(clip, tris, np.ascontiguousarray(colors, dtype=np.float64), cull, image, depth)
    covered = depth > 0
    if wireframe:
        draw_wireframe(clip, tris, cull, np.asarray(wire_color, np.float64), 1e-4, image, depth)
    return image, covered, int(n)


def auto_exposure(image: np.ndarray, covered: np.ndarray) -> float:
    lum = image[covered] @ LUMINANCE
    lum = lum[lum > 0]
    if lum.size == 0:
        return 1.0
    top = float(np.percentile(lum, AUTO_EXPOSURE_PERCENTILE))
    return 1.0 / top if top > 0 else 1.0


def encode_srgb8(image: np.ndarray, exposure: float) -> np.ndarray:
    """Exposed linear values -> 8-bit sRGB (colour-science's IEC 61966-2-1 encoding)."""
    from .io.color import srgb_encode

    return np.round(np.clip(srgb_encode(np.clip(image * exposure, 0.0, 1.0)), 0.0, 1.0) * 255.0).astype(np.uint8)


def render(baked, output, *, camera: str | None = None, width: int = 640, height: int | None = None,
           wireframe: bool = False, time: float | None = None, exposure: float | None = None) -> RenderResult:
    """Render ``baked`` (a USD file) to ``output`` (.exr linear, .png display-encoded).

    camera: a ``UsdGeom.Camera`` prim path, ``"auto"`` for an automatic framing, or
    None for the stage's first camera if it has one, else automatic.
    exposure: display scale factor for PNG (EV is log2 of it); None = automatic.
    """
    from .io import images
    from .io.usd_view import auto_camera, camera_aspect, camera_matrices, first_camera, open_stage, read_view_meshes

    out = Path(os.fspath(output))
    ext = out.suffix.lower()
    if ext not in (".exr", ".png"):
        raise OutputError(f"{out}: output must end in .exr or .png")
    if not out.parent.exists():
        raise OutputError(f"{out}: directory {out.parent} does not exist")
    stage = open_stage(baked)
    meshes = read_view_meshes(stage, time)
    cam = camera if camera is not None else (first_camera(stage) or "auto")
    if height is None:
        height = int(round(width / camera_aspect(stage, cam))) if cam != "auto" else int(round(width * 0.75))
    aspect = width / height
    if cam == "auto":
        view, proj = auto_camera(meshes.points, meshes.up_axis, aspect)
    else:
        view, proj = camera_matrices(stage, cam, aspect, time)
    image, covered, n = render_arrays(
        meshes.points, meshes.triangles, meshes.colors, view, proj, width, height, wireframe=wireframe,
        cull=~meshes.double_sided,
    )
    exp = auto_exposure(image, covered) if exposure is None else float(exposure)
    if not (exp > 0 and math.isfinite(exp)):
        raise OutputError(f"exposure must be a positive number, got {exposure!r}")
    if ext == ".exr":
        images.write_exr(out, image.astype(np.float32), channels=["R", "G", "B"],
                         metadata={"radiosity_usd:units": "W sr^-1 m^-2", "radiosity_usd:camera": cam})
    else:
        images.write_rgb8_png(out, encode_srgb8(image, exp))
    return RenderResult(image=image, covered=covered, exposure=exp, triangles=n, camera=cam)
