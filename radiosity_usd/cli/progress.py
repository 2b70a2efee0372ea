"""Progress display for ``bake`` (shots, residual energy) and ``batch`` (jobs).

On a terminal: one self-redrawing line (a bar, counts, elapsed time), with
messages printed above it.  Elsewhere (a pipe, a log file, ``--json``): no
redrawing, plain lines, one per event worth a line (a finished or failed job;
per-shot lines only with ``verbose``).  No dependency beyond the standard library.
"""

from __future__ import annotations

import math
import os
import shutil
import sys
import time

BAR, LINES = "bar", "lines"


def choose_mode(stream, *, plain: bool = False) -> str:
    """``"bar"`` when ``stream`` is a terminal (and ``TERM`` is not ``dumb``) and not ``plain``; else ``"lines"``."""
    if plain:
        return LINES
    try:
        tty = stream.isatty()
    except (AttributeError, ValueError):
        tty = False
    return BAR if tty and os.environ.get("TERM", "") != "dumb" else LINES


class Bar:
    """A one-line bar redrawn in place with ``\\r``; ``message`` prints a line above it."""

    def __init__(self, stream=None, *, width: int = 24, min_interval: float = 0.1):
        self.stream = stream or sys.stderr
        self.width = width
        self.min_interval = min_interval
        self._shown = 0
        self._last = 0.0
        self._line = ""
        self.t0 = time.perf_counter()

    def update(self, fraction: float, text: str, *, force: bool = False) -> None:
        now = time.perf_counter()
        if not force and now - self._last < self.min_interval:
            return
        self._last = now
        f = min(max(fraction, 0.0), 1.0) if math.isfinite(fraction) else 0.0
        n = int(round(f * self.width))
        line = f"[{'#' * n}{'.' * (self.width - n)}] {text}  {now - self.t0:.1f} s"
        cols = shutil.get_terminal_size((100, 20)).columns - 1
        self._line = line[:cols]
        self._draw()

    def _draw(self) -> None:
        pad = max(0, self._shown - len(self._line))
        self.stream.write("\r" + self._line + " " * pad)
        self.stream.flush()
        self._shown = len(self._line)

    def clear(self) -> None:
        if self._shown:
            self.stream.write("\r" + " " * self._shown + "\r")
            self.stream.flush()
            self._shown = 0

    def message(self, text: str) -> None:
        self.clear()
        self.stream.write(text + "\n")
        if self._line:
            self._draw()
        else:
            self.stream.flush()

    def close(self) -> None:
        self.clear()
        self._line = ""


def residual_fraction(residual: float, tolerance: float) -> float:
    """How far shooting has come, on a log scale: 0 at residual 1 (nothing shot), 1 at the tolerance."""
    if not (residual > 0) or not (0 < tolerance < 1):
        return 1.0
    return min(1.0, max(0.0, math.log(residual) / math.log(tolerance)))


class BakeProgress:
    """A ``progress(shot, residual)`` callback for :func:`radiosity_usd.api.bake`.

    ``mode`` ``"bar"``: a bar of the residual (log scale, full at ``tolerance``)
    with the shot count; ``"lines"``: silent unless ``verbose`` (then one line a
    shot).  ``verbose`` on a terminal prints the per-shot lines above the bar."""

    def __init__(self, *, tolerance: float = 1e-3, mode: str = LINES, verbose: bool = False, stream=None):
        self.stream = stream or sys.stderr
        self.tolerance = tolerance
        self.verbose = verbose
        self.bar = Bar(self.stream) if mode == BAR else None
        self.shots = 0
        self.residual = 1.0

    def __call__(self, shot: int, residual: float) -> None:
        self.shots, self.residual = shot, residual
        line = f"shot {shot}: residual {residual:.3e}"
        if self.bar is not None:
            if self.verbose:
                self.bar.message(line)
            self.bar.update(residual_fraction(residual, self.tolerance),
                            f"shot {shot}  residual {residual:.2e} (stop at {self.tolerance:.0e})")
        elif self.verbose:
            print(line, file=self.stream, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


class BatchProgress:
    """An ``on_event`` callback for :func:`radiosity_usd.batch.run_batch`: a bar of finished
    jobs on a terminal (failures and retries printed above it), else one line per event."""

    def __init__(self, total: int, *, mode: str = LINES, verbose: bool = False, stream=None):
        self.stream = stream or sys.stderr
        self.total = total
        self.verbose = verbose
        self.bar = Bar(self.stream) if mode == BAR else None
        self.counts = {"baked": 0, "skipped": 0, "failed": 0}
        self.done = 0
        self.running = {}
        self.remote = None  # the Dask scheduler's address once jobs are submitted there
        self._draw(force=True)

    def _say(self, text: str) -> None:
        if self.bar is not None:
            self.bar.message(text)
        else:
            print(text, file=self.stream, flush=True)

    def _draw(self, force: bool = False) -> None:
        if self.bar is None:
            return
        c = self.counts
        if self.remote:
            state = f"on {self.remote}"
        else:
            state = f"running {len(self.running)}" if self.running or self.done else "starting workers"
        self.bar.update(self.done / self.total if self.total else 1.0,
                        f"{self.done}/{self.total} jobs  baked {c['baked']}  skipped {c['skipped']}  "
                        f"failed {c['failed']}  {state}", force=force)

    def __call__(self, event) -> None:
        kind = event[0]
        if kind == "done":
            rec = event[1]
            self.running.pop(rec["index"], None)
            self.done += 1
            self.counts[rec["status"]] = self.counts.get(rec["status"], 0) + 1
            if self.bar is None or self.verbose or rec["status"] == "failed":
                self._say(describe_record(rec, self.done, self.total))
            self._draw(force=True)
        elif kind == "start":
            self.running[event[1]] = event[2]
            if self.verbose:
                self._say(f"start job {event[1]} on pid {event[2]} (attempt {event[3]})")
            self._draw()
        elif kind == "retry":
            self.running.pop(event[1], None)
            self._say(f"retry job {event[1]}: {event[3]} (attempt {event[2]} of it lost)")
            self._draw(force=True)
        elif kind == "submitted":
            self.remote = event[2]
            if self.verbose:
                self._say(f"submitted {event[1]} jobs to {event[2]}")
            self._draw(force=True)
        elif kind == "tick":
            self._draw()
        elif kind == "warm" and self.verbose:
            self._say(f"worker {event[1]} warmed the numba cache in {event[2]:.2f} s")
        elif kind == "shot" and self.verbose:
            self._say(f"job {event[1]} shot {event[2]}: residual {event[3]:.3e}")
            self._draw()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def describe_record(rec: dict, n: int | None = None, total: int | None = None) -> str:
    """One line for a finished job of a batch report."""
    where = f"[{n}/{total}] " if n is not None else ""
    name = os.path.basename(rec["input"]) + ("" if rec.get("time_code") is None else f" @ {rec['time_code']:g}")
    if rec.get("frames"):
        name += f" @ {len(rec['frames'])} frames"
    if rec["status"] == "failed":
        prim = f" ({rec['prim']})" if rec.get("prim") else ""
        return f"{where}failed {name}{prim}: {rec.get('error')}"
    if rec["status"] == "cancelled":
        return f"{where}cancelled {name}"
    parts = [f"{rec['time_s']:.2f} s" if rec.get("time_s") is not None else None,
             f"{rec['vertices']} vertices" if rec.get("vertices") is not None else None,
             f"{rec['shots']} shots" if rec.get("shots") is not None else None,
             f"residual {rec['residual']:.1e}" if rec.get("residual") is not None else None]
    detail = ", ".join(p for p in parts if p)
    return f"{where}{rec['status']} {name} -> {rec['output']}" + (f" ({detail})" if detail else "")


def bake_progress(input_path, overrides: dict, *, verbose: bool = False, quiet: bool = False, stream=None):
    """The ``progress`` callback ``radiosity-usd bake`` passes to :func:`radiosity_usd.api.bake`:
    a bar on a terminal (unless ``quiet``), per-shot lines with ``verbose``, else None."""
    stream = stream or sys.stderr
    mode = choose_mode(stream, plain=quiet)
    if mode == LINES and not verbose:
        return None
    tolerance = 1e-3
    if mode == BAR:
        from ..api import resolve_bake_settings
        from ..errors import RadiosityError

        try:  # the bar is full at the tolerance the bake will use (stage settings, then flags)
            tolerance = resolve_bake_settings(input_path, overrides)[0].tolerance
        except RadiosityError:
            pass  # the bake reports it
    return BakeProgress(tolerance=tolerance, mode=mode, verbose=verbose, stream=stream)


def closing_after(function, progress):
    """``function`` wrapped so that ``progress.close()`` runs when it returns or raises
    (Ctrl-C included), leaving the terminal line clean; ``function`` itself when ``progress`` is None."""
    if progress is None:
        return function

    def wrapped(*args, **kwargs):
        try:
            return function(*args, **kwargs)
        finally:
            progress.close()

    return wrapped
