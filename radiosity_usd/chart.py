"""The speed-versus-accuracy chart of ``benchmarks/speed_accuracy.py`` (``radiosity-usd chart``).

A record is a dict with at least ``scene``, ``method``, ``label`` (the
setting), ``time_s`` (wall seconds) and the error metrics
``mean_relative_error``, ``max_relative_error``, ``mean_delta_e2000``.
:func:`plot_speed_accuracy` draws one panel per scene: time on a log axis
against the error (log), one line per method (its points in order of time),
and the Pareto front over all methods of the scene (no other point is both
faster and more accurate) as a dashed step line with ringed points.
matplotlib is optional (the ``chart`` extra) and imported only here.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from .errors import OutputError, RadiosityError

#: colours and markers by method (stable across charts)
STYLE = {
    "hybrid": ("#1b6ca8", "o"),
    "hemicube": ("#d1495b", "s"),
    "wallace": ("#3c8d2f", "^"),
}

METRICS = {
    "mean_relative_error": "mean relative error",
    "max_relative_error": "max relative error",
    "mean_delta_e2000": "mean ΔE2000 (tone-mapped)",
}


def pareto_front(times, errors) -> np.ndarray:
    """(n,) bool: the points no other point beats in both time and error (ties: the first kept)."""
    t = np.asarray(times, float)
    e = np.asarray(errors, float)
    n = t.shape[0]
    keep = np.ones(n, bool)
    for i in range(n):
        better_or_equal = (t <= t[i]) & (e <= e[i])
        strictly = (t < t[i]) | (e < e[i])
        dominated = better_or_equal & strictly
        same = (t == t[i]) & (e == e[i]) & (np.arange(n) < i)
        keep[i] = not (dominated.any() or same.any())
    return keep


def _pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:  # pragma: no cover - depends on the environment
        raise RadiosityError("the chart needs matplotlib: pip install 'radiosity_usd[chart]'") from None
    return plt


def _save_atomic(fig, path: Path, fmt: str):
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=f".{fmt}", dir=path.parent)
    os.close(fd)
    try:
        # metadata without dates, so a rerun with the same numbers gives the same SVG
        meta = {"Date": None} if fmt == "svg" else {}
        fig.savefig(tmp, format=fmt, dpi=110, bbox_inches="tight", metadata=meta)
        os.replace(tmp, path)
    except OSError as exc:
        raise OutputError(f"{path}: cannot write the chart ({exc})") from None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def plot_speed_accuracy(records: list[dict], outputs, *, metric: str = "mean_relative_error", title: str | None = None):
    """Write the chart to every path in ``outputs`` (format from the suffix: .png, .svg).  Returns the paths."""
    if metric not in METRICS:
        raise RadiosityError(f"unknown metric {metric!r}; choose one of {', '.join(METRICS)}")
    if not records:
        raise RadiosityError("no benchmark records to chart")
    plt = _pyplot()
    scenes = list(dict.fromkeys(r["scene"] for r in records))
    cols = min(2, len(scenes))
    rows = (len(scenes) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(6.2 * cols, 4.4 * rows), squeeze=False)
    floor = 1e-6
    for ax, scene in zip(axes.ravel(), scenes):
        rs = [r for r in records if r["scene"] == scene and np.isfinite(r.get(metric, np.nan))]
        t = np.array([r["time_s"] for r in rs])
        e = np.maximum(np.array([r[metric] for r in rs]), floor)
        for method in dict.fromkeys(r["method"] for r in rs):
            idx = [i for i, r in enumerate(rs) if r["method"] == method]
            idx.sort(key=lambda i: t[i])
            colour, marker = STYLE.get(method, ("#555555", "x"))
            ax.plot(t[idx], e[idx], marker=marker, color=colour, lw=1.4, ms=5, label=method)
            for i in idx:
                ax.annotate(rs[i]["label"], (t[i], e[i]), textcoords="offset points", xytext=(4, 3),
                            fontsize=6.5, color=colour)
        front = np.nonzero(pareto_front(t, e))[0]
        front = front[np.argsort(t[front])]
        if front.size:
            ax.step(t[front], e[front], where="post", ls="--", color="black", lw=0.9, label="Pareto front")
            ax.scatter(t[front], e[front], s=90, facecolors="none", edgecolors="black", lw=1.0, zorder=3)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(scene, fontsize=10)
        ax.set_xlabel("wall time (s, log)")
        ax.set_ylabel(METRICS[metric] + " (log)")
        ax.grid(True, which="both", alpha=0.25)
        ax.legend(fontsize=7.5, loc="best")
    for ax in axes.ravel()[len(scenes):]:
        ax.set_visible(False)
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    written = []
    for out in outputs:
        out = Path(out)
        fmt = out.suffix.lstrip(".").lower()
        if fmt not in ("png", "svg"):
            raise RadiosityError(f"{out}: chart format must be .png or .svg")
        _save_atomic(fig, out, fmt)
        written.append(out)
    plt.close(fig)
    return written
