"""Images through OpenImageIO: EXR with raw float values, PNG with a colour scale and a legend.

Arrays are ``(height, width)`` or ``(height, width, channels)``, row 0 at the
top.  The colour scale runs from blue (lowest) to white (highest) as in thesis
§3.2 (Fig. 3.13); its luminance rises strictly, so it reads the same in grey.
"""

from __future__ import annotations

import contextlib
import math
import os
import secrets
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from ..errors import OutputError

#: Colour-scale stops (linear position, display RGB): blue -> purple -> red -> orange -> yellow -> white.
SCALE_STOPS = np.array([
    [0.0, 0.0, 0.0, 1.0],
    [0.2, 0.6, 0.0, 0.6],
    [0.4, 1.0, 0.0, 0.0],
    [0.6, 1.0, 0.5, 0.0],
    [0.8, 1.0, 1.0, 0.0],
    [1.0, 1.0, 1.0, 1.0],
])
#: Colour of undefined (NaN) values.
NAN_COLOUR = (0.5, 0.5, 0.5)
#: Rec. 709 luminance weights, used to check the scale is monotone.

# 3 x 5 digit glyphs for the legend when OpenImageIO has no font to render text with
_GLYPHS = {
    "0": "111101101101111", "1": "010110010010111", "2": "111001111100111", "3": "111001111001111",
    "4": "101101111001001", "5": "111100111001111", "6": "111100111101111", "7": "111001001001001",
    "8": "111101111101111", "9": "111101111001111", "-": "000000111000000", "+": "000010111010000",
    ".": "000000000000010", "e": "000111101110011", "%": "101001010100101", " ": "000000000000000",
}


def colour_scale(t: np.ndarray) -> np.ndarray:
    """Map ``t`` in [0, 1] (any shape) to RGB (..., 3) in [0, 1]; NaN maps to :data:`NAN_COLOUR`."""
    t = np.asarray(t, dtype=np.float64)
    out = np.empty(t.shape + (3,))
    tc = np.clip(np.nan_to_num(t, nan=0.0), 0.0, 1.0)
    for c in range(3):
        out[..., c] = np.interp(tc, SCALE_STOPS[:, 0], SCALE_STOPS[:, c + 1])
    out[np.isnan(t)] = NAN_COLOUR
    return out


def _check_dir(path: Path) -> None:
    if not path.parent.exists():
        raise OutputError(f"{path}: directory {path.parent} does not exist; create it first")


@contextlib.contextmanager
def _atomic(path: Path):
    """Yield a temporary file name beside ``path`` (same extension); on success it
    replaces ``path``, on failure it is removed: never a half-written image."""
    tmp = path.with_name(f".{path.stem}.{secrets.token_hex(4)}.tmp{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)


def write_rgb8_png(path, pixels: np.ndarray) -> None:
    """Write display-encoded (h, w, 3) uint8 pixels as a PNG."""
    path = Path(path)
    _check_dir(path)
    arr = np.ascontiguousarray(pixels, dtype=np.uint8)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise ValueError(f"write_rgb8_png wants (h, w, 3) pixels, got {arr.shape}")
    h, w, _ = arr.shape
    with _atomic(path) as tmp:
        out = oiio.ImageOutput.create(str(tmp))
        if out is None or not out.open(str(tmp), oiio.ImageSpec(w, h, 3, oiio.UINT8)):
            raise OutputError(f"{path}: cannot write PNG ({oiio.geterror()})")
        ok = out.write_image(arr)
        out.close()
        if not ok:
            raise OutputError(f"{path}: writing PNG failed ({oiio.geterror()})")


def write_exr(path, data: np.ndarray, channels: list[str] | None = None, metadata: dict | None = None) -> None:
    """Write float data (h, w) or (h, w, c) as a 32-bit float EXR (raw values, NaN kept)."""
    path = Path(path)
    _check_dir(path)
    arr = np.asarray(data, dtype=np.float32)
    if arr.ndim == 2:
        arr = arr[..., None]
    h, w, c = arr.shape
    spec = oiio.ImageSpec(w, h, c, oiio.FLOAT)
    if channels is not None:
        if len(channels) != c:
            raise ValueError(f"{len(channels)} channel names for {c} channels")
        spec.channelnames = tuple(channels)
    elif c == 1:
        spec.channelnames = ("Y",)
    for k, v in (metadata or {}).items():
        spec.attribute(str(k), str(v))
    spec.attribute("compression", "zip")
    with _atomic(path) as tmp:
        out = oiio.ImageOutput.create(str(tmp))
        if out is None or not out.open(str(tmp), spec):
            raise OutputError(f"{path}: cannot write EXR ({oiio.geterror()})")
        ok = out.write_image(np.ascontiguousarray(arr))
        out.close()
        if not ok:
            raise OutputError(f"{path}: writing EXR failed ({oiio.geterror()})")


def read_image(path) -> np.ndarray:
    """Read an image as float32 (h, w, c)."""
    buf = oiio.ImageBuf(str(path))
    if buf.has_error:
        raise OutputError(f"{path}: cannot read image ({buf.geterror()})")
    return np.asarray(buf.get_pixels(oiio.FLOAT))


def _draw_glyphs(img: np.ndarray, x: int, y: int, text: str, scale: int, colour) -> None:
    """Draw ``text`` with the built-in 3 x 5 glyphs, top-left at (x, y)."""
    for ch in text:
        g = _GLYPHS.get(ch, _GLYPHS[" "])
        for k, bit in enumerate(g):
            if bit == "1":
                r, c = divmod(k, 3)
                y0, x0 = y + r * scale, x + c * scale
                img[max(0, y0):max(0, y0 + scale), max(0, x0):max(0, x0 + scale)] = colour
        x += 4 * scale


def _label(value: float) -> str:
    if value == 0 or not math.isfinite(value):
        return f"{value:g}"
    if 1e-2 <= abs(value) < 1e4:
        return f"{value:.3g}"
    return f"{value:.1e}".replace("e-0", "e-").replace("e+0", "e")


def write_png(path, data: np.ndarray, lo: float | None = None, hi: float | None = None, *, log: bool = False,
              title: str | None = None, ticks: int = 5, legend_width: int = 90, use_font: bool = True) -> dict:
    """Write (h, w) values as an 8-bit PNG with the blue-to-white scale and a legend bar on the right.

    ``lo``/``hi`` default to the finite minimum/maximum (positive values only
    when ``log``).  Values outside are clamped, NaN is grey.  Tick labels are
    rendered with OpenImageIO's ``render_text`` when a font is available,
    else with built-in digit glyphs (``use_font=False`` forces those).
    ``title`` goes into the PNG's ImageDescription.
    Returns the range and tick values used.
    """
    path = Path(path)
    _check_dir(path)
    v = np.asarray(data, dtype=np.float64)
    if v.ndim != 2:
        raise ValueError(f"write_png wants (h, w) values, got {v.shape}")
    finite = v[np.isfinite(v) & ((v > 0) if log else True)]
    if lo is None:
        lo = float(finite.min()) if finite.size else (1.0 if log else 0.0)
    if hi is None:
        hi = float(finite.max()) if finite.size else lo + 1.0
    if log and not lo > 0:
        raise ValueError("log scale needs lo > 0")
    if not hi > lo:
        hi = lo * 10 if log else lo + 1.0
    fwd = (lambda x: np.log10(x)) if log else (lambda x: x)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (fwd(np.where(v > 0, v, np.nan) if log else v) - fwd(lo)) / (fwd(hi) - fwd(lo))
    if log:
        t = np.where(np.isfinite(v) & (v <= 0), 0.0, t)  # zero energy: the bottom of the scale
    h, w = v.shape
    pad = 6
    bar_w = 14
    H = max(h, 80)
    img = np.ones((H + 2 * pad, w + legend_width + 3 * pad, 3))
    img[pad:pad + h, pad:pad + w] = colour_scale(t)
    # legend bar: top = hi, bottom = lo
    bx = w + 2 * pad
    ramp = np.linspace(1.0, 0.0, H)[:, None]
    img[pad:pad + H, bx:bx + bar_w] = colour_scale(np.repeat(ramp, bar_w, axis=1))
    img[pad - 1, bx - 1:bx + bar_w + 1] = 0
    img[pad + H, bx - 1:bx + bar_w + 1] = 0
    img[pad:pad + H, bx - 1] = 0
    img[pad:pad + H, bx + bar_w] = 0
    tick_vals = []
    labels = []
    for k in range(ticks):
        f = k / (ticks - 1)
        val = 10 ** (math.log10(lo) + f * (math.log10(hi) - math.log10(lo))) if log else lo + f * (hi - lo)
        row = pad + int(round((1 - f) * (H - 1)))
        img[row, bx + bar_w:bx + bar_w + 4] = 0
        tick_vals.append(val)
        labels.append((row, _label(val)))
    buf = oiio.ImageBuf(np.ascontiguousarray(img.astype(np.float32)))
    rendered = False
    if use_font:
        rendered = True
        for row, text in labels:
            ok = oiio.ImageBufAlgo.render_text(buf, bx + bar_w + 6, row + 4, text, 11, "", (0.0, 0.0, 0.0))
            rendered = rendered and ok
    if not rendered:
        img2 = img.copy()
        for row, text in labels:
            _draw_glyphs(img2, bx + bar_w + 6, row - 2, text, 1, 0.0)
        buf = oiio.ImageBuf(np.ascontiguousarray(img2.astype(np.float32)))
    if title:
        buf.specmod().attribute("ImageDescription", title)
    with _atomic(path) as tmp:
        if not buf.write(str(tmp), oiio.UINT8):
            raise OutputError(f"{path}: cannot write PNG ({buf.geterror()})")
    return {"lo": lo, "hi": hi, "log": log, "ticks": tick_vals, "font": rendered}
