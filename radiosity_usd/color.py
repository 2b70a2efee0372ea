"""Colour conversions at the package boundary (colour-science does the colorimetry).

Colours are linear RGB with channels on the last axis.  ``colour`` is imported
lazily (it costs about a second) with its import-time warnings silenced.
"""

from __future__ import annotations

import functools
import warnings

import numpy as np

from .errors import SchemaError

#: The RGB space the Scene uses unless said otherwise (linear, D65 white).
WORKING_COLOURSPACE = "ITU-R BT.709"


@functools.lru_cache(maxsize=1)
def _colour():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import colour
    return colour


def blackbody_rgb(kelvin) -> np.ndarray:
    """Linear Rec.709 colour of a blackbody at ``kelvin``, normalised to luminance Y = 1.

    kelvin : float or array_like (...,) of temperatures in K (> 0).
    Returns (..., 3) float64 (``(3,)`` for a scalar).

    Path: CCT -> CIE 1960 uv on the Planckian locus (Planck's law integrated
    against the CIE 1931 2 degree observer, colour's "Planck 1900") -> xy ->
    XYZ with Y = 1 -> linear Rec.709 (same D65 white, so no adaptation).  Below
    about 1900 K the locus leaves the Rec.709 gamut; negative channels are then
    clipped to 0 and the colour rescaled to Y = 1 again.
    """
    t = np.asarray(kelvin, dtype=np.float64)
    if not np.all(np.isfinite(t)) or np.any(t <= 0):
        raise SchemaError(f"colour temperature must be a finite number of kelvin above 0, got {kelvin!r}")
    return _blackbody_rgb_cached(tuple(np.ravel(t).tolist())).reshape(t.shape + (3,)).copy()


@functools.lru_cache(maxsize=256)
def _blackbody_rgb_cached(temps: tuple[float, ...]) -> np.ndarray:
    colour = _colour()
    t = np.asarray(temps, dtype=np.float64)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        uv = colour.temperature.CCT_to_uv_Planck1900(t)
        xy = colour.UCS_uv_to_xy(uv)
        XYZ = colour.xy_to_XYZ(xy)
        space = colour.RGB_COLOURSPACES[WORKING_COLOURSPACE]
        rgb = colour.XYZ_to_RGB(XYZ, space, illuminant=None, chromatic_adaptation_transform=None)
    rgb = np.reshape(np.asarray(rgb, dtype=np.float64), (-1, 3))
    if np.any(rgb < 0):
        rgb = np.clip(rgb, 0.0, None)
        luminance = rgb @ np.asarray(space.matrix_RGB_to_XYZ[1], dtype=np.float64)
        rgb = rgb / luminance[:, None]
    rgb.setflags(write=False)
    return rgb



def srgb_encode(linear) -> np.ndarray:
    """IEC 61966-2-1 sRGB encoding (colour-science's ``cctf_encoding``) of linear values in [0, 1]."""
    return np.asarray(_colour().cctf_encoding(np.asarray(linear, dtype=np.float64), function="sRGB"), np.float64)
