"""Error maps of the form-factor methods over a cross-section of space (thesis §3.2-3.3, Fig. 3.13-3.17).

Set-up (§3.2): a unit-area source ``A_i`` in the plane z = 0 centred at the
origin, emitting upwards with power ``B_i A_i = 1``; its long side (aspect
1:a) runs along x.  A small patch of area ``dA_j = 1e-4`` at each point of the
cross-section y = 0, facing the source centre, receives the energy
``E = F(dA_j -> A_i) dA_j / A_i`` (§3.2: here the form factor ``F(A_i -> dA_j)``
equals the energy).  §3.3 adds a 0.5 x 0.5 obstacle parallel to the source at
height 0.25 above its centre, optionally shifted along x (Fig. 3.17: 0.25).

Visibility per method as in §3.3: the hemicube tests the source centre, the
disk methods each disk centre; the reference is ``analytic`` with exact
visibility: the source clipped by the obstacle's shadow from the receiving
point, then Baum (:func:`exact_visible_form_factors`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .formfactors import FORM_FACTOR_METHODS, polygon_frame, received_energy
from .kernels.ff_methods import shadowed_form_factors

#: §3.2: the receiving patch's area and the source's area and power.
RECEIVER_AREA = 1e-4
SOURCE_AREA = 1.0
SOURCE_POWER = 1.0
#: §3.3: the obstacle's side and height above the source.
OBSTACLE_SIDE = 0.5
OBSTACLE_HEIGHT = 0.25


def source_polygon(aspect: float = 1.0) -> np.ndarray:
    """The unit-area source of aspect 1:``aspect``, long side along x, wound so it emits to +z."""
    if not aspect > 0:
        raise ValueError(f"aspect must be > 0, got {aspect}")
    a = math.sqrt(aspect) / 2.0
    b = 1.0 / math.sqrt(aspect) / 2.0
    return np.array([[-a, -b, 0.0], [a, -b, 0.0], [a, b, 0.0], [-a, b, 0.0]])


def obstacle_polygon(shift: float = 0.0, side: float = OBSTACLE_SIDE, height: float = OBSTACLE_HEIGHT) -> np.ndarray:
    """The §3.3 obstacle: a ``side`` x ``side`` square at ``height`` above the source centre, moved by ``shift`` along x."""
    h = side / 2.0
    return np.array([[shift - h, -h, height], [shift + h, -h, height], [shift + h, h, height], [shift - h, h, height]])


def segments_blocked(polygon: np.ndarray):
    """An ``occluded(origins, targets)`` callable: True where the segment crosses the convex planar ``polygon``."""
    centre, _, frame = polygon_frame(polygon)
    n = frame[2]
    verts = np.asarray(polygon, dtype=np.float64)

    def occluded(origins, targets):
        o = np.asarray(origins, dtype=np.float64)
        t = np.asarray(targets, dtype=np.float64)
        do = (o - centre) @ n
        dt = (t - centre) @ n
        cross = (do * dt) < 0.0  # the endpoints are strictly on opposite sides of the plane
        with np.errstate(divide="ignore", invalid="ignore"):
            s = do / (do - dt)
        hit = o + s[:, None] * (t - o)
        inside = cross.copy()
        m = verts.shape[0]
        for e in range(m):
            a, b = verts[e], verts[(e + 1) % m]
            side = np.cross(b - a, hit - a) @ n
            inside &= side >= 0.0
        return inside

    return occluded


def exact_visible_form_factors(points, normals, source, obstacle=None) -> np.ndarray:
    """``F(dA_j -> visible part of source)``: Baum's formula on the source minus the obstacle's shadow.

    points, normals : (k, 3); source : (n, 3) convex; obstacle : (m, 3) convex
    or None.  See :func:`radiosity_usd.kernels.ff_methods.shadowed_form_factors`.
    """
    pts = np.ascontiguousarray(np.atleast_2d(points), dtype=np.float64)
    nrm = np.ascontiguousarray(np.atleast_2d(normals), dtype=np.float64)
    src = np.ascontiguousarray(source, dtype=np.float64)
    if obstacle is None:
        return FORM_FACTOR_METHODS["analytic"](pts, nrm, src)
    centre, _, frame = polygon_frame(src)
    return shadowed_form_factors(pts, nrm, src, np.ascontiguousarray(obstacle, dtype=np.float64), centre, frame)


@dataclass
class CrossSection:
    """A grid of receiving points in the plane y = 0 above the source, facing its centre.

    x in [-half_width, half_width], z in (0, height]; pixel centres, row 0 at the top.
    """

    aspect: float = 1.0
    resolution: int = 120
    half_width: float | None = None
    height: float | None = None
    points: np.ndarray = field(init=False)
    normals: np.ndarray = field(init=False)
    shape: tuple[int, int] = field(init=False)

    def __post_init__(self):
        long_side = math.sqrt(self.aspect)
        if self.half_width is None:
            self.half_width = max(1.0, 0.5 * long_side + 0.5)
        if self.height is None:
            self.height = self.half_width
        w = int(self.resolution)
        if w < 2:
            raise ValueError(f"resolution must be >= 2, got {self.resolution}")
        h = max(1, int(round(w * self.height / (2 * self.half_width))))
        dx = 2 * self.half_width / w
        dz = self.height / h
        x = -self.half_width + (np.arange(w) + 0.5) * dx
        z = self.height - (np.arange(h) + 0.5) * dz
        X, Z = np.meshgrid(x, z)
        self.points = np.ascontiguousarray(np.stack([X.ravel(), np.zeros(X.size), Z.ravel()], axis=1))
        d = -self.points
        self.normals = np.ascontiguousarray(d / np.linalg.norm(d, axis=1)[:, None])
        self.shape = (h, w)


def energy_map(section: CrossSection, method: str, *, obstacle: np.ndarray | None = None, exact: bool = False,
               **options) -> np.ndarray:
    """Energy (h, w) received by the §3.2 patch at each point of ``section`` by ``method``.

    ``exact=True`` (with ``method="analytic"``) uses exact visibility; the
    other methods test visibility their own way (§3.3).  ``options`` go to the
    method (``resolution=``, ``coverage=`` for the hemicube, ``disks=``).
    """
    src = source_polygon(section.aspect)
    if method == "analytic":
        if obstacle is not None and not exact:
            raise ValueError("analytic with an obstacle needs exact=True (exact visibility)")
        f = exact_visible_form_factors(section.points, section.normals, src, obstacle)
    else:
        occ = None if obstacle is None else segments_blocked(obstacle)
        kw = dict(options)
        if method == "hemicube":
            kw.setdefault("areas", RECEIVER_AREA)
        f = FORM_FACTOR_METHODS[method](section.points, section.normals, src, occluded=occ, **kw)
    e = received_energy(f, RECEIVER_AREA, SOURCE_AREA, SOURCE_POWER)
    return e.reshape(section.shape)


def relative_error(estimate: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Signed ``(estimate - reference) / reference``; 0 where both are 0, NaN where only the reference is."""
    est = np.asarray(estimate, dtype=np.float64)
    ref = np.asarray(reference, dtype=np.float64)
    out = np.full(ref.shape, np.nan)
    pos = ref > 0
    out[pos] = (est[pos] - ref[pos]) / ref[pos]
    out[~pos & (est == 0)] = 0.0
    return out


def cross_section_maps(methods=("analytic", "hemicube", "wallace", "wong_disk"), aspect: float = 1.0,
                       obstacle: bool = False, shift: float = 0.0, resolution: int = 120, **options) -> dict:
    """Energy and relative-error maps for each method; the reference is exact ``analytic``.

    Returns ``{"reference": (h, w), "energy": {m: (h, w)}, "error": {m: (h, w)}, "section": CrossSection}``.
    ``options``: ``hemicube_resolution``, ``coverage``, ``disks``.
    """
    unknown = set(methods) - set(FORM_FACTOR_METHODS)
    if unknown:
        raise ValueError(f"unknown methods {sorted(unknown)}; choose from {sorted(FORM_FACTOR_METHODS)}")
    sec = CrossSection(aspect=aspect, resolution=resolution)
    obs = obstacle_polygon(shift) if obstacle else None
    ref = energy_map(sec, "analytic", obstacle=obs, exact=True)
    per = {
        "hemicube": {k: v for k, v in (("resolution", options.get("hemicube_resolution")), ("coverage", options.get("coverage"))) if v is not None},
        "wallace": {"disks": options["disks"]} if options.get("disks") else {},
        "wong_disk": {"disks": options["disks"]} if options.get("disks") else {},
        "analytic": {},
    }
    energy, error = {}, {}
    for m in methods:
        energy[m] = ref if m == "analytic" else energy_map(sec, m, obstacle=obs, **per[m])
        error[m] = relative_error(energy[m], ref)
    return {"reference": ref, "energy": energy, "error": error, "section": sec}


def write_cross_section(out_dir, maps: dict, tag: str, error_range: float = 0.5) -> list[Path]:
    """Write each method's energy (EXR + log-scale PNG) and relative error (EXR + PNG over ±``error_range``)."""
    from .io.images import write_exr, write_png

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ref = maps["reference"]
    pos = ref[ref > 0]
    lo = float(pos.min()) if pos.size else 1e-8
    hi = float(pos.max()) if pos.size else 1.0
    lo = max(lo, hi * 1e-4)
    written = []
    sec = maps["section"]
    meta = {"radiosity_usd:aspect": sec.aspect, "radiosity_usd:half_width": sec.half_width, "radiosity_usd:height": sec.height}
    summary = {}
    for m, e in maps["energy"].items():
        base = out / f"{tag}_{m}"
        write_exr(base.with_name(base.name + "_energy.exr"), e, metadata=meta)
        write_png(base.with_name(base.name + "_energy.png"), e, lo, hi, log=True, title=f"{tag} {m} energy")
        written += [base.with_name(base.name + "_energy.exr"), base.with_name(base.name + "_energy.png")]
        if m != "analytic":
            err = maps["error"][m]
            write_exr(base.with_name(base.name + "_error.exr"), err, metadata=meta)
            write_png(base.with_name(base.name + "_error.png"), err, -error_range, error_range,
                      title=f"{tag} {m} relative error")
            written += [base.with_name(base.name + "_error.exr"), base.with_name(base.name + "_error.png")]
            finite = np.abs(err[np.isfinite(err)])
            summary[m] = {"mean_abs_rel_error": float(finite.mean()) if finite.size else None,
                          "max_abs_rel_error": float(finite.max()) if finite.size else None}
    (out / f"{tag}_summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    written.append(out / f"{tag}_summary.json")
    return written
