"""Texture images through OpenImageIO, decoded to linear colour in the working space.

A :class:`Texture` is what a ``UsdUVTexture`` node contributes to the bake: its
image as linear RGB in the stage's working colour space with the node's
``scale`` and ``bias`` applied, its wrap modes and the ``UsdTransform2d`` of its
``st`` input.  Sampling follows the UsdPreviewSurface specification: ``st``
(0, 0) is the lower-left corner of the image, texel centres sit at half-integer
positions, filtering is bilinear.

Colour: the file's colour space is the ``colorSpace`` metadata of the
``inputs:file`` attribute when authored, else ``inputs:sourceColorSpace``:
``sRGB`` decodes the sRGB curve, ``raw`` passes values through, ``auto`` (the
default) means sRGB for 8-bit images and linear for 16-bit and float ones
(OpenImageIO's ``oiio:ColorSpace`` is honoured when it says linear or sRGB).
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass, field

import numpy as np
import OpenImageIO as oiio

from .color import DEFAULT_COLOR_SPACE, convert_color

#: wrap modes of UsdUVTexture, as the codes the sampling kernel takes
WRAP_CODES = {"repeat": 0, "mirror": 1, "clamp": 2, "black": 3, "useMetadata": 0}


class TextureReadError(Exception):
    """The file cannot be read as an image (the reader warns and falls back)."""


@dataclass
class Texture:
    label: str
    """The shader prim the texture came from, for messages."""
    path: str
    """The resolved file path."""
    image: np.ndarray
    """(H, W, 3) float64: linear RGB in the working space, row 0 at the top, scale and bias applied."""
    wrap_s: int = 0
    wrap_t: int = 0
    st_transform: np.ndarray = field(default_factory=lambda: np.eye(3))
    """(3, 3): ``[s', t', 1] = st_transform @ [s, t, 1]`` (UsdTransform2d)."""
    primvar: str = "st"
    """The texture-coordinate primvar its ``st`` input reads."""

    def mean(self) -> np.ndarray:
        return self.image.reshape(-1, 3).mean(axis=0)


def file_color_space(source_color_space: str, pixel_format: str, oiio_space: str) -> str:
    """The OpenUSD colour-space name an image is encoded in (see the module docstring)."""
    token = (source_color_space or "auto").strip()
    if token == "raw":
        return "raw"
    if token == "sRGB":
        return "srgb_rec709_scene"
    lowered = (oiio_space or "").lower()
    if "srgb" in lowered:
        return "srgb_rec709_scene"
    if "linear" in lowered or lowered in ("lin_rec709", "lin_srgb", "scene_linear"):
        return "lin_rec709_scene"
    return "srgb_rec709_scene" if pixel_format in ("uint8", "int8") else "lin_rec709_scene"


@functools.lru_cache(maxsize=32)
def _read_pixels(path: str) -> tuple[np.ndarray, str, str]:
    """(H, W, C) float32 pixels as stored (not decoded), pixel format, oiio:ColorSpace."""
    if "<UDIM>" in path or "<udim>" in path.lower():
        raise TextureReadError("UDIM tile sets are not supported")
    if not os.path.isfile(path):
        raise TextureReadError("file not found")
    buf = oiio.ImageBuf(path)
    if buf.has_error:
        raise TextureReadError(buf.geterror().strip().splitlines()[0] if buf.geterror().strip() else "unreadable")
    spec = buf.spec()
    pixels = buf.get_pixels(oiio.FLOAT)
    if buf.has_error or pixels is None:
        raise TextureReadError(buf.geterror().strip() or "pixels unreadable")
    pixels = np.asarray(pixels, dtype=np.float32)
    if pixels.ndim == 2:
        pixels = pixels[:, :, None]
    if pixels.ndim == 4:  # (depth, H, W, C) volume: take the first slice
        pixels = pixels[0]
    fmt = str(spec.format)
    space = spec.get_string_attribute("oiio:ColorSpace", "")
    pixels.setflags(write=False)
    return pixels, fmt, space


def load_texture(
    path: str,
    *,
    label: str,
    source_color_space: str = "auto",
    file_space_override: str | None = None,
    working_space: str = DEFAULT_COLOR_SPACE,
    scale=(1.0, 1.0, 1.0, 1.0),
    bias=(0.0, 0.0, 0.0, 0.0),
    channels: str = "rgb",
    wrap_s: str = "useMetadata",
    wrap_t: str = "useMetadata",
    st_transform: np.ndarray | None = None,
    primvar: str = "st",
) -> Texture:
    """Read and decode one texture; raises :class:`TextureReadError` when unreadable."""
    pixels, fmt, oiio_space = _read_pixels(path)
    c = pixels.shape[2]
    if channels == "rgb":
        if c >= 3:
            rgb = pixels[:, :, :3]
        else:  # grey (or grey + alpha): replicate the first channel
            rgb = np.repeat(pixels[:, :, :1], 3, axis=2)
    else:  # one channel ("r", "g", "b", "a") feeding a colour: replicated
        k = "rgba".index(channels)
        if k >= c:
            k = 0 if channels != "a" or c < 2 else c - 1
        rgb = np.repeat(pixels[:, :, k : k + 1], 3, axis=2)
    space = file_space_override or file_color_space(source_color_space, fmt, oiio_space)
    linear = convert_color(rgb.astype(np.float64), space, working_space)
    scale = np.asarray(scale, np.float64)[:3]
    bias = np.asarray(bias, np.float64)[:3]
    image = np.ascontiguousarray(linear * scale + bias)
    return Texture(
        label=label,
        path=path,
        image=image,
        wrap_s=WRAP_CODES.get(wrap_s, 0),
        wrap_t=WRAP_CODES.get(wrap_t, 0),
        st_transform=np.eye(3) if st_transform is None else np.asarray(st_transform, np.float64),
        primvar=primvar,
    )
