"""Colour conversions at the package boundary (colour-science does the colorimetry).

Colours are linear RGB with channels on the last axis.  ``colour`` is imported
lazily (it costs about a second) with its import-time warnings silenced.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
import warnings

import numpy as np

from ..errors import SchemaError



@functools.lru_cache(maxsize=1)
def _colour():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import colour
    return colour


def blackbody_rgb(kelvin, space: str | None = None) -> np.ndarray:
    """Linear RGB colour of a blackbody at ``kelvin``, normalised to luminance Y = 1,
    in the OpenUSD colour space ``space`` (default linear Rec.709).

    kelvin : float or array_like (...,) of temperatures in K (> 0).
    Returns (..., 3) float64 (``(3,)`` for a scalar).

    Path: CCT -> CIE 1960 uv on the Planckian locus (Planck's law integrated
    against the CIE 1931 2 degree observer, colour's "Planck 1900") -> xy ->
    XYZ with Y = 1 -> linear RGB of ``space`` (the colour is absolute, so no
    chromatic adaptation).  Where the locus leaves the space's gamut (below
    about 1900 K for Rec.709) negative channels are clipped to 0 and the colour
    rescaled to Y = 1 again.
    """
    t = np.asarray(kelvin, dtype=np.float64)
    if not np.all(np.isfinite(t)) or np.any(t <= 0):
        raise SchemaError(f"colour temperature must be a finite number of kelvin above 0, got {kelvin!r}")
    rgb = _blackbody_rgb_cached(tuple(np.ravel(t).tolist()), space or DEFAULT_COLOR_SPACE)
    return rgb.reshape(t.shape + (3,)).copy()


@functools.lru_cache(maxsize=256)
def _blackbody_rgb_cached(temps: tuple[float, ...], space_name: str) -> np.ndarray:
    colour = _colour()
    t = np.asarray(temps, dtype=np.float64)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        uv = colour.temperature.CCT_to_uv_Planck1900(t)
        xy = colour.UCS_uv_to_xy(uv)
        XYZ = np.reshape(np.asarray(colour.xy_to_XYZ(xy), dtype=np.float64), (-1, 3))
    to_xyz = color_space(space_name).to_xyz
    rgb = np.linalg.solve(to_xyz, XYZ.T).T
    if np.any(rgb < 0):
        rgb = np.clip(rgb, 0.0, None)
        rgb = rgb / (rgb @ to_xyz[1])[:, None]
    rgb.setflags(write=False)
    return rgb


def srgb_encode(linear) -> np.ndarray:
    """IEC 61966-2-1 sRGB encoding (colour-science's ``cctf_encoding``) of linear values in [0, 1]."""
    return np.asarray(_colour().cctf_encoding(np.asarray(linear, dtype=np.float64), function="sRGB"), np.float64)


# ----------------------------------------------------------------------------
# scene-referred colour spaces (UsdColorSpaceAPI names, e.g. "lin_ap1_scene")

#: the colour space of colours without an authored one (OpenUSD's default)
DEFAULT_COLOR_SPACE = "lin_rec709_scene"
#: names meaning "not colour: pass the values through"
DATA_COLOR_SPACES = ("raw", "data", "identity", "unknown", "")


@dataclass(frozen=True)
class ColorSpace:
    """A scene-referred RGB space as OpenUSD defines it (``Gf.ColorSpace``).

    ``to_xyz`` maps linear RGB to CIE XYZ (column vectors); the transfer function
    decodes an encoded value ``v`` as ``v / phi`` below ``k0`` and
    ``((v + bias) / (1 + bias)) ** gamma`` above (sRGB: gamma 2.4, bias 0.055).
    """

    name: str
    to_xyz: np.ndarray  # (3, 3)
    white_xy: tuple[float, float]
    gamma: float
    bias: float
    k0: float
    phi: float
    is_data: bool

    @property
    def is_linear(self) -> bool:
        return self.gamma == 1.0 and self.bias == 0.0


@functools.lru_cache(maxsize=64)
def color_space(name: str) -> ColorSpace:
    """The named space (any ``Gf.ColorSpaceNames`` value); SchemaError if unknown."""
    from pxr import Gf

    name = str(name or "")
    if name in DATA_COLOR_SPACES:
        return ColorSpace(name, np.eye(3), (1 / 3, 1 / 3), 1.0, 0.0, 1e9, 1.0, True)
    if not Gf.ColorSpace.IsValid(name):
        raise SchemaError(f"unknown colour space {name!r} (OpenUSD names such as lin_rec709_scene, lin_ap1_scene, srgb_rec709_scene)")
    cs = Gf.ColorSpace(name)
    m = cs.GetRGBToXYZ()
    to_xyz = np.array([[m[i][j] for j in range(3)] for i in range(3)], dtype=np.float64)
    white = cs.GetPrimariesAndWhitePoint()[3]
    k0, phi = cs.GetTransferFunctionParams()
    return ColorSpace(name, to_xyz, (float(white[0]), float(white[1])), float(cs.GetGamma()),
                      float(cs.GetLinearBias()), float(k0), float(phi), bool(cs.IsData()))


def decode_transfer(values, space: ColorSpace) -> np.ndarray:
    """Encoded values of ``space`` to linear (identity for linear and data spaces)."""
    v = np.asarray(values, dtype=np.float64)
    if space.is_data or space.is_linear:
        return v.copy()
    a, g = space.bias, space.gamma
    high = np.power(np.maximum(v + a, 0.0) / (1.0 + a), g)
    low = v / space.phi
    return np.where(v < space.k0, low, high)


@functools.lru_cache(maxsize=256)
def _conversion_matrix(src: str, dst: str) -> np.ndarray:
    """Linear ``src`` RGB to linear ``dst`` RGB, with Bradford adaptation between
    different white points (colour-science's chromatic adaptation)."""
    colour = _colour()
    a, b = color_space(src), color_space(dst)
    m = np.asarray(a.to_xyz)
    if not np.allclose(a.white_xy, b.white_xy, atol=1e-5):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            w_a = colour.xy_to_XYZ(np.array(a.white_xy))
            w_b = colour.xy_to_XYZ(np.array(b.white_xy))
            cat = colour.adaptation.matrix_chromatic_adaptation_VonKries(w_a, w_b, transform="Bradford")
        m = np.asarray(cat, dtype=np.float64) @ m
    out = np.linalg.solve(b.to_xyz, m)
    out.setflags(write=False)
    return out


def convert_color(rgb, src: str, dst: str) -> np.ndarray:
    """Colours authored in space ``src`` (encoded as that space says) as linear ``dst``.

    A data space on either side passes the values through unchanged.
    """
    rgb = np.asarray(rgb, dtype=np.float64)
    a, b = color_space(src), color_space(dst)
    if a.is_data or b.is_data:
        return rgb.copy()
    lin = decode_transfer(rgb, a)
    if a.name == b.name or (np.allclose(a.to_xyz, b.to_xyz) and a.white_xy == b.white_xy):
        return lin
    return lin @ _conversion_matrix(a.name, b.name).T
