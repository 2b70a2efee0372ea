"""The speed-versus-accuracy chart of ``benchmarks/speed_accuracy.py`` (``radiosity-usd chart``).

A record is a dict with at least ``scene``, ``method``, ``label`` (the
setting), ``time_s`` (wall seconds) and the error metrics
``mean_relative_error``, ``max_relative_error``, ``mean_delta_e2000``.
:func:`plot_speed_accuracy` draws one panel per scene: time on a log axis
against the error (log), one line per method (its points in order of time),
and the Pareto front over all methods of the scene (no other point is both
faster and more accurate) as a dashed step line with ringed, numbered points.
Beside each panel a table lists every point (number, method, setting, time,
error): the points carry no text of their own, which overlapped where points
crowd.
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
    fig, grid = plt.subplots(rows, 2 * cols, figsize=(8.4 * cols, 4.6 * rows), squeeze=False,
                             gridspec_kw={"width_ratios": [3.0, 1.5] * cols})
    axes = grid[:, 0::2]
    keys = grid[:, 1::2]
    floor = 1e-6
    for ax, key, scene in zip(axes.ravel(), keys.ravel(), scenes):
        rs = [r for r in records if r["scene"] == scene and np.isfinite(r.get(metric, np.nan))]
        t = np.array([r["time_s"] for r in rs])
        e = np.maximum(np.array([r[metric] for r in rs]), floor)
        for method in dict.fromkeys(r["method"] for r in rs):
            idx = [i for i, r in enumerate(rs) if r["method"] == method]
            idx.sort(key=lambda i: t[i])
            colour, marker = STYLE.get(method, ("#555555", "x"))
            ax.plot(t[idx], e[idx], marker=marker, color=colour, lw=1.4, ms=5, label=method)
        front = np.nonzero(pareto_front(t, e))[0]
        front = front[np.argsort(t[front])]
        if front.size:
            ax.step(t[front], e[front], where="post", ls="--", color="black", lw=0.9, label="Pareto front")
            ax.scatter(t[front], e[front], s=90, facecolors="none", edgecolors="black", lw=1.0, zorder=3)
            for i in front:
                ax.annotate(str(i + 1), (t[i], e[i]), textcoords="offset points", xytext=(5, 4), fontsize=7,
                            fontweight="bold")
        on_front = set(front.tolist())
        key.axis("off")
        lines = [f"{'*' if i in on_front else ' '}{i + 1:>2} {r['method'][:4]:4} {r['label'][:22]:22} "
                 f"{t[i]:7.3g} s {e[i]:8.2e}" for i, r in enumerate(rs)]
        key.text(0.0, 1.0, "  #  method setting" + " " * 17 + "time     error\n" + "\n".join(lines),
                 family="monospace", fontsize=6.2, va="top", ha="left", transform=key.transAxes)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.xaxis.set_minor_formatter(plt.NullFormatter())  # the minor labels of a short log axis overlap
        ax.set_title(scene, fontsize=10)
        ax.set_xlabel("wall time (s, log)")
        ax.set_ylabel(METRICS[metric] + " (log)")
        ax.grid(True, which="both", alpha=0.25)
        ax.legend(fontsize=7.5, loc="best")
    for ax in list(axes.ravel()[len(scenes):]) + list(keys.ravel()[len(scenes):]):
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
