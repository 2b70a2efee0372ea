"""Batch bakes: a TOML configuration -> one job per (input, time code), run on local
worker processes or on a Dask distributed cluster, with a JSON report.

The configuration format is documented in ``pipelines/README.md``.  The pieces:

* :func:`load_config` reads and validates a TOML file (one-line
  :class:`~radiosity_usd.errors.SchemaError` naming the file and key) and
  expands it into :class:`Job` records (inputs by path or glob, output names
  from a pattern, settings with per-input overrides, time codes);
* :func:`run_job` runs one job in whatever process it lands in: it skips the
  bake when the output exists with matching provenance (:func:`up_to_date`),
  else calls :func:`radiosity_usd.api.bake` (which writes atomically); it never
  raises for a failing input, it returns a record with the reason;
* :func:`run_batch` runs the jobs on ``workers`` spawned processes
  (``workers=0``: in this process, for debugging), or through
  ``distributed.Client(scheduler)``; a worker process that dies takes its jobs
  back into the queue (up to ``MAX_ATTEMPTS`` tries each), Ctrl-C cancels what
  has not finished, and leftover temporary files of the atomic writes are
  removed, so no partial output is ever left behind.

Every worker warms the numba cache once with a tiny bake before its first job.
"""

from __future__ import annotations

import contextlib
import fnmatch
import glob
import hashlib
import json
import logging
import math
import os
import re
import signal
import tempfile
import threading
import time
import tomllib
from collections import deque
from dataclasses import dataclass, field

from .errors import OutputError, RadiosityError, SchemaError
from .interrupts import held

#: tries per job when the worker process running it dies (killed, out of memory)
MAX_ATTEMPTS = 3

#: job statuses in a report
BAKED, SKIPPED, FAILED, CANCELLED = "baked", "skipped", "failed", "cancelled"

#: keys of the configuration's top level, of an ``[[override]]`` entry
_TOP_KEYS = {"inputs", "exclude", "output", "frames", "settings", "override"}
_OVERRIDE_KEYS = {"match", "output", "frames", "settings"}
#: placeholders of the output pattern
_PATTERN_KEYS = ("stem", "name", "parent", "index", "frame")


@dataclass
class Job:
    """One bake: ``input`` at ``time_code`` (None: the default time) -> ``output``.

    ``overrides`` are settings keys (snake_case, as :func:`radiosity_usd.api.resolve_bake_settings`
    takes them) over the stage's ``RadiositySettings``; paths are absolute."""

    index: int
    input: str
    output: str
    time_code: float | None = None
    overrides: dict = field(default_factory=dict)
    frames: list | None = None
    """Time codes baked into time samples of the one output (``api.bake(frames=...)``);
    exclusive with ``time_code``."""

    @property
    def label(self) -> str:
        if self.frames is not None:
            return f"{os.path.basename(self.input)} @ {len(self.frames)} frames"
        t = "" if self.time_code is None else f" @ {_frame_value(self.time_code)}"
        return f"{os.path.basename(self.input)}{t}"


@dataclass
class BatchConfig:
    path: str
    jobs: list


# ------------------------------------------------------------------ configuration
def _settings_key(name: str, where: str) -> str:
    """A RadiositySettings attribute name (``maxEdge``) or its snake_case key -> the key."""
    from .io.usd_settings import SETTINGS_ATTRIBUTES

    if name in SETTINGS_ATTRIBUTES:
        return SETTINGS_ATTRIBUTES[name]
    if name in SETTINGS_ATTRIBUTES.values():
        return name
    raise SchemaError(f"{where}: unknown setting {name!r} (RadiositySettings names: {', '.join(sorted(SETTINGS_ATTRIBUTES))})")


def _settings(table, where: str) -> dict:
    from .io.usd_settings import check_setting

    if not isinstance(table, dict):
        raise SchemaError(f"{where} must be a table of RadiositySettings names, got {table!r}")
    out = {}
    for name, value in table.items():
        key = _settings_key(name, where)
        out[key] = check_setting(key, value, f"{where}.{name}")
    return out


def _frames(value, where: str) -> list[float] | None:
    """``"A:B"`` / ``"A:B:STEP"`` (inclusive), a number, or a list of numbers -> time codes."""
    if value is None:
        return None
    if isinstance(value, bool):
        raise SchemaError(f"{where} must be \"A:B\", \"A:B:STEP\", a number or a list of numbers, got {value!r}")
    if isinstance(value, (int, float)):
        value = [value]
    if isinstance(value, str):
        parts = value.split(":")
        try:
            nums = [float(p) for p in parts]
        except ValueError:
            nums = None
        if nums is None or len(nums) not in (2, 3) or not all(math.isfinite(x) for x in nums):
            raise SchemaError(f"{where} must be \"A:B\" or \"A:B:STEP\" with numbers, got {value!r}")
        a, b = nums[0], nums[1]
        step = nums[2] if len(nums) == 3 else 1.0
        if not step > 0 or b < a:
            raise SchemaError(f"{where}: need A <= B and STEP > 0, got {value!r}")
        n = int(math.floor((b - a) / step + 1e-9)) + 1
        return [a + i * step for i in range(n)]
    if isinstance(value, list) and value:
        out = []
        for v in value:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise SchemaError(f"{where} must list finite numbers (time codes), got {v!r}")
            out.append(float(v))
        if len(set(out)) != len(out):
            raise SchemaError(f"{where} lists a time code twice: {value!r}")
        return out
    raise SchemaError(f"{where} must be \"A:B\", \"A:B:STEP\", a number or a non-empty list of numbers, got {value!r}")


def _frame_value(t: float):
    return int(t) if float(t).is_integer() else float(t)


def _bake_takes_frames() -> bool:
    import inspect

    from .api import bake

    return "frames" in inspect.signature(bake).parameters


def _output_name(pattern: str, where: str, *, input_path: str, index: int, time_code) -> str:
    stem, _ = os.path.splitext(os.path.basename(input_path))
    values = {
        "stem": stem,
        "name": os.path.basename(input_path),
        "parent": os.path.basename(os.path.dirname(input_path)),
        "index": index,
        "frame": "default" if time_code is None else _frame_value(time_code),
    }
    try:
        return pattern.format_map(values)
    except KeyError as e:
        raise SchemaError(f"{where}: unknown placeholder {{{e.args[0]}}} (known: {', '.join('{' + k + '}' for k in _PATTERN_KEYS)})") from None
    except (ValueError, IndexError) as e:
        raise SchemaError(f"{where}: bad output pattern {pattern!r} ({e})") from None


def _string_list(value, where: str) -> list[str]:
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not value or not all(isinstance(v, str) and v for v in value):
        raise SchemaError(f"{where} must be a path/glob string or a non-empty list of them, got {value!r}")
    return value


def load_config(path) -> BatchConfig:
    """Read the TOML batch configuration at ``path`` and expand it into jobs (see pipelines/README.md)."""
    path = os.path.abspath(os.fspath(path))
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise SchemaError(f"{path}: no such batch configuration") from None
    except OSError as e:
        raise SchemaError(f"{path}: cannot read ({e.strerror})") from None
    except tomllib.TOMLDecodeError as e:
        raise SchemaError(f"{path}: not valid TOML ({e})") from None
    return config_from_dict(data, path)


def config_from_dict(data: dict, path: str) -> BatchConfig:
    """Jobs of a parsed configuration; relative paths are relative to ``path``'s directory."""
    base = os.path.dirname(os.path.abspath(path))
    name = os.path.basename(path)
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise SchemaError(f"{name}: unknown key(s) {', '.join(unknown)} (known: {', '.join(sorted(_TOP_KEYS))})")
    for key in ("inputs", "output"):
        if key not in data:
            raise SchemaError(f"{name}: missing {key!r}")
    pattern = data["output"]
    if not isinstance(pattern, str) or not pattern:
        raise SchemaError(f"{name}: output must be a path pattern string, got {pattern!r}")
    settings = _settings(data.get("settings", {}), f"{name}: settings")
    frames = _frames(data.get("frames"), f"{name}: frames")

    # inputs: literal paths are kept even when missing (that job fails and is reported); globs must match
    inputs = []
    for entry in _string_list(data["inputs"], f"{name}: inputs"):
        full = os.path.join(base, os.path.expanduser(entry))
        if any(c in entry for c in "*?["):
            found = sorted(p for p in glob.glob(full, recursive=True) if os.path.isfile(p))
            if not found:
                raise SchemaError(f"{name}: inputs pattern {entry!r} matches no files (relative to {base})")
            inputs.extend(found)
        else:
            inputs.append(full)
    excludes = _string_list(data["exclude"], f"{name}: exclude") if "exclude" in data else []
    seen, kept = set(), []
    for p in inputs:
        p = os.path.normpath(p)
        rel = os.path.relpath(p, base).replace(os.sep, "/")
        if p in seen or any(fnmatch.fnmatchcase(rel, e) or fnmatch.fnmatchcase(os.path.basename(p), e) for e in excludes):
            continue
        seen.add(p)
        kept.append(p)

    overrides = data.get("override", [])
    if isinstance(overrides, dict):
        overrides = [overrides]
    if not isinstance(overrides, list):
        raise SchemaError(f"{name}: override must be an array of tables ([[override]]), got {overrides!r}")
    parsed = []
    for i, o in enumerate(overrides):
        where = f"{name}: override[{i}]"
        if not isinstance(o, dict):
            raise SchemaError(f"{where} must be a table, got {o!r}")
        bad = sorted(set(o) - _OVERRIDE_KEYS)
        if bad:
            raise SchemaError(f"{where}: unknown key(s) {', '.join(bad)} (known: {', '.join(sorted(_OVERRIDE_KEYS))})")
        if not isinstance(o.get("match"), str) or not o["match"]:
            raise SchemaError(f"{where}: missing 'match' (a glob against the input's path relative to the configuration, or its file name)")
        if "output" in o and (not isinstance(o["output"], str) or not o["output"]):
            raise SchemaError(f"{where}: output must be a path pattern string, got {o['output']!r}")
        parsed.append((o["match"], o.get("output"), _frames(o.get("frames"), f"{where}.frames"),
                       _settings(o.get("settings", {}), f"{where}.settings"), where))
    for m, *_rest, where in parsed:
        if not any(fnmatch.fnmatchcase(os.path.relpath(p, base).replace(os.sep, "/"), m)
                   or fnmatch.fnmatchcase(os.path.basename(p), m) for p in kept):
            raise SchemaError(f"{where}: match {m!r} selects none of the inputs")

    jobs, outputs = [], {}
    for p in kept:
        rel = os.path.relpath(p, base).replace(os.sep, "/")
        job_settings, job_frames, job_pattern, pattern_where = dict(settings), frames, pattern, f"{name}: output"
        for m, out, fr, st, where in parsed:
            if fnmatch.fnmatchcase(rel, m) or fnmatch.fnmatchcase(os.path.basename(p), m):
                job_settings.update(st)
                if fr is not None:
                    job_frames = fr
                if out is not None:
                    job_pattern, pattern_where = out, f"{where}.output"
        # {frame} in the pattern: one job (and output) per time code; else all the
        # frames go into time samples of one output, one job (api.bake(frames=...))
        per_frame = job_frames is None or "{frame" in job_pattern or len(job_frames) == 1
        if not per_frame and not _bake_takes_frames():
            raise SchemaError(f"{pattern_where}: put {{frame}} in the output pattern (one output per frame)")
        for t in (job_frames or [None]) if per_frame else [None]:
            idx = len(jobs)
            out = os.path.normpath(os.path.join(base, os.path.expanduser(
                _output_name(job_pattern, pattern_where, input_path=p, index=idx, time_code=t))))
            if out in outputs:
                raise SchemaError(f"{name}: {os.path.basename(p)} and {outputs[out]} would both write {out}; "
                                  "put {stem} (and {frame} for one output per frame) in the output pattern")
            if out == p:
                raise SchemaError(f"{name}: the output of {rel} would overwrite its input")
            outputs[out] = f"{os.path.basename(p)}" + ("" if t is None else f" @ {_frame_value(t)}")
            jobs.append(Job(index=idx, input=p, output=out, time_code=t, overrides=job_settings,
                            frames=None if per_frame else list(job_frames)))
    if not jobs:
        raise SchemaError(f"{name}: no inputs left after exclude")
    return BatchConfig(path=os.path.abspath(path), jobs=jobs)


# ------------------------------------------------------------------ one job
def expected_settings_sha256(job: Job, scene=None) -> str:
    """The ``settings_sha256`` a bake of ``job`` records (api.bake's rule), without solving."""
    from .api import resolve_bake_settings, settings_sha256
    from .io.usd_reader import read_stage

    settings, _, _ = resolve_bake_settings(job.input, job.overrides)
    if scene is None:  # a frame range records the settings resolved against its last frame
        scene = read_stage(job.input, time=job.frames[-1] if job.frames else job.time_code)
    return settings_sha256(settings.resolved(scene))


def up_to_date(job: Job) -> tuple[bool, str, dict]:
    """(True, "", recorded provenance) when ``job.output`` is a bake of ``job.input`` at
    ``job.time_code`` with the same settings and every input layer's content unchanged;
    else (False, reason, {})."""
    from .io.provenance import check_bake, read_bake_provenance

    if not os.path.isfile(job.output):
        return False, "no output yet", {}
    try:
        data = read_bake_provenance(job.output)
        stale = check_bake(job.output)
    except RadiosityError as e:
        return False, str(e), {}
    if stale:
        return False, stale[0], {}
    rec_input = str(data.get("input", {}).get("path", ""))
    if os.path.normpath(rec_input) != os.path.normpath(job.input):
        return False, f"the output was baked from {rec_input}", {}
    want_t = "frames" if job.frames else ("default" if job.time_code is None else float(job.time_code))
    if data.get("time_code") != want_t:
        return False, f"the output was baked at time {data.get('time_code')}, not {want_t}", {}
    if job.frames and [float(f) for f in data.get("frames", [])] != [float(f) for f in job.frames]:
        return False, "the frame range changed", {}
    from .api import resolve_bake_settings

    _, resolved, _ = resolve_bake_settings(job.input, job.overrides)
    if bool(data.get("flatten", False)) != bool(resolved.get("flatten") or False):
        return False, "the flatten option changed", {}
    if data.get("settings_sha256") != expected_settings_sha256(job):
        return False, "the settings changed", {}
    return True, "", dict(data)


_PRIM_TOKEN = re.compile(r"(?<![\w./~-])(/[A-Za-z_]\w*(?:/[A-Za-z_]\w*)*)(?![\w/-])")


def prim_in_message(message: str) -> str | None:
    """The first USD prim path a one-line error names, or None; file paths (whose
    directory exists on this machine) are not prim paths."""
    for m in _PRIM_TOKEN.finditer(message):
        p = m.group(1)
        parent = os.path.dirname(p)
        if os.path.exists(p) or (parent != "/" and os.path.isdir(parent)):
            continue
        return p
    return None


#: one bake at a time per process: numba's default (workqueue) threading layer must not be
#: entered from two threads at once, as a Dask worker with --nthreads > 1 would
_bake_lock = threading.Lock()

_event_sink = None  # set in worker processes: a queue for ("start"/"shot", ...) events
_verbose_events = False


def _emit(*event) -> None:
    if _event_sink is not None:
        with contextlib.suppress(Exception):
            _event_sink.put(event)


def run_job(job: Job, force: bool = False, attempt: int = 1, *, check_only: bool = False) -> dict | None:
    """Bake (or skip) one job and return its report record; a failing input gives
    ``status="failed"`` with ``error`` and ``prim``, never an exception
    (KeyboardInterrupt excepted).  ``check_only``: the record of a skipped job, or
    None when the job would bake."""
    from .api import bake

    t0 = time.perf_counter()
    rec = {"index": job.index, "input": job.input, "output": job.output,
           "time_code": job.time_code, "frames": job.frames, "status": None, "time_s": None, "vertices": None, "elements": None,
           "shots": None, "rays": None, "residual": None, "converged": None, "attempts": attempt,
           "worker": f"{os.uname().nodename}:{os.getpid()}", "reason": None, "error": None, "prim": None}
    if check_only:
        try:
            fresh, _, data = up_to_date(job)
        except Exception:  # noqa: BLE001  (the bake itself reports what is wrong with the input)
            return None
        if not fresh:
            return None
    else:
        _emit("start", job.index, os.getpid(), attempt)
    try:
        if not force:
            fresh, why, data = (True, "", data) if check_only else up_to_date(job)
            if fresh:
                stats = dict(data.get("stats", {}))
                rec.update(status=SKIPPED, reason="up to date",
                           **{k: stats.get(k) for k in ("vertices", "elements", "shots", "rays", "residual", "converged")})
                rec["time_s"] = time.perf_counter() - t0
                return _json_safe(rec)
            rec["reason"] = why
        else:
            rec["reason"] = "forced"
        directory = os.path.dirname(job.output)
        if not os.path.isdir(directory):
            try:
                os.makedirs(directory, exist_ok=True)
            except OSError as e:
                raise OutputError(f"{directory}: cannot create the output directory ({e.strerror})") from None
        def shot_event(shot, residual):
            _emit("shot", job.index, shot, residual)

        progress = shot_event if _verbose_events else None
        extra = {"frames": job.frames} if job.frames else {}
        with _bake_lock:
            result = bake(job.input, job.output, overrides=job.overrides, time_code=job.time_code,
                          progress=progress, **extra)
        s = result.stats
        rec.update(status=BAKED, **{k: s.get(k) for k in ("vertices", "elements", "shots", "rays", "residual", "converged")})
        rec["warnings"] = list(result.scene.warnings)
    except RadiosityError as e:
        rec.update(status=FAILED, error=str(e), prim=prim_in_message(str(e)))
    except Exception as e:  # noqa: BLE001  (failure isolation: a bug on one input must not stop the batch)
        rec.update(status=FAILED, error=f"{type(e).__name__}: {e}", prim=prim_in_message(str(e)))
    rec["time_s"] = time.perf_counter() - t0
    return _json_safe(rec)


def _json_safe(rec: dict) -> dict:
    out = {}
    for k, v in rec.items():
        if hasattr(v, "item") and not isinstance(v, (list, dict, str)):
            v = v.item()
        out[k] = v
    return out


def warm_worker() -> float:
    """Load (or compile) the numba kernels with a tiny bake in a temporary directory; seconds taken.

    A failing warm-up is logged, not raised: the worker stays up and its jobs report the real error."""
    from .api import bake
    from .scenes.samples import parallel_squares

    t0 = time.perf_counter()
    try:
        with _bake_lock, tempfile.TemporaryDirectory(prefix="radiosity_usd-warm-") as d:
            src = parallel_squares(os.path.join(d, "warm.usda"), receiver_reflectance=0.5)
            bake(str(src), os.path.join(d, "warm_baked.usda"), overrides={"max_edge": 0.5})
    except Exception as e:  # noqa: BLE001  (warm-up is an optimisation; the jobs report errors)
        logging.getLogger("radiosity_usd").warning("worker warm-up bake failed: %s", e)
    return time.perf_counter() - t0


def _init_local_worker(events, verbose: bool, threads: int) -> None:
    global _event_sink, _verbose_events
    # Ctrl-C goes to the whole process group; the parent decides what stops (it terminates us)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _event_sink = events
    _verbose_events = verbose
    # N workers share the cores: each runs its parallel kernels on cores / N threads
    from .kernels._jit import set_threads

    set_threads(threads)
    seconds = warm_worker()
    _emit("warm", os.getpid(), seconds)


# ------------------------------------------------------------------ temporary files
def _tmp_pattern(output: str) -> re.Pattern:
    stem, ext = os.path.splitext(os.path.basename(output))
    return re.compile(r"^\." + re.escape(stem) + r"\.tmp-(\d+)-[0-9a-f]+" + re.escape(ext) + r"$")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_temporaries(jobs, *, dead_pids=()) -> list[str]:
    """Remove the atomic writer's temporary files (``.STEM.tmp-PID-HEX.EXT``) beside the jobs'
    outputs that a dead process (a killed worker) left behind; returns the removed paths."""
    removed = []
    by_dir = {}
    for job in jobs:
        by_dir.setdefault(os.path.dirname(job.output), []).append(_tmp_pattern(job.output))
    for directory, patterns in by_dir.items():
        try:
            names = os.listdir(directory)
        except OSError:
            continue
        for n in names:
            for pat in patterns:
                m = pat.match(n)
                if m and (int(m.group(1)) in dead_pids or not _pid_alive(int(m.group(1)))):
                    with contextlib.suppress(OSError):
                        os.remove(os.path.join(directory, n))
                        removed.append(os.path.join(directory, n))
                    break
    return removed


# ------------------------------------------------------------------ running
class Interrupted(Exception):
    """Raised by :func:`run_batch` after Ctrl-C; ``report`` holds what had finished."""

    def __init__(self, report: dict):
        super().__init__("interrupted")
        self.report = report


def _cancelled(job: Job, reason: str) -> dict:
    return {"index": job.index, "input": job.input, "output": job.output, "time_code": job.time_code,
            "frames": job.frames, "status": CANCELLED, "time_s": None, "vertices": None, "elements": None, "shots": None, "rays": None,
            "residual": None, "converged": None, "attempts": 0, "worker": None, "reason": reason,
            "error": None, "prim": None}


def _failed(job: Job, error: str, attempts: int) -> dict:
    rec = _cancelled(job, "")
    rec.update(status=FAILED, error=error, attempts=attempts, reason=None)
    return rec


def _run_inline(jobs, force, on_event, verbose):
    global _event_sink, _verbose_events

    class _Sink:
        def put(self, event):
            on_event(event)

    _event_sink, _verbose_events = _Sink(), verbose
    try:
        for job in jobs:
            rec = run_job(job, force)
            on_event(("done", rec))
            yield rec
    finally:
        _event_sink, _verbose_events = None, False


def _run_local(jobs, workers, force, on_event, verbose, threads):
    import multiprocessing as mp
    import queue as queue_mod
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    ctx = mp.get_context("spawn")
    events = None
    pending = deque((job, 1) for job in jobs)
    dead_pids = set()

    def drain():
        while events is not None:
            try:
                ev = events.get_nowait()
            except (queue_mod.Empty, OSError, ValueError):
                return
            on_event(ev)

    while pending:
        # a fresh event queue per pool: a worker killed while writing to one may leave it locked
        events = ctx.Queue()
        pool = ProcessPoolExecutor(max_workers=min(workers, len(pending)), mp_context=ctx,
                                   initializer=_init_local_worker, initargs=(events, verbose, threads))
        inflight = {}
        broken = False
        try:
            while (pending and not broken) or inflight:
                while pending and not broken and len(inflight) < workers:
                    job, attempt = pending.popleft()
                    try:
                        inflight[pool.submit(run_job, job, force, attempt)] = (job, attempt)
                    except BrokenProcessPool:
                        pending.appendleft((job, attempt))
                        broken = True
                # Ctrl-C must not raise inside the wait: a KeyboardInterrupt raised while a
                # threading.Condition re-acquires its lock leaves it unlocked and turns into
                # "RuntimeError: release unlocked lock"; held() raises it after the block
                with held():
                    done, _ = wait(list(inflight), timeout=0.2, return_when=FIRST_COMPLETED)
                    drain()
                on_event(("tick",))
                for fut in done:
                    job, attempt = inflight.pop(fut)
                    try:
                        rec = fut.result()
                    except BrokenProcessPool:
                        broken = True
                        if attempt < MAX_ATTEMPTS:
                            on_event(("retry", job.index, attempt, "a worker process died"))
                            pending.appendleft((job, attempt + 1))
                            continue
                        rec = _failed(job, f"the worker process died {attempt} times while baking it "
                                           "(killed, or out of memory)", attempt)
                    on_event(("done", rec))
                    yield rec
            if broken:
                dead_pids.update(pool._processes or {})  # noqa: SLF001  (the pids of the broken pool)
        except BaseException:
            # Ctrl-C (or a bug here): stop the workers now; their half-written files are removed below
            procs = list((getattr(pool, "_processes", None) or {}).values())
            for p in procs:
                with contextlib.suppress(Exception):
                    p.terminate()
            pool.shutdown(wait=False, cancel_futures=True)
            for p in procs:
                with contextlib.suppress(Exception):
                    p.join(5)
            dead_pids.update(p.pid for p in procs if p.pid)
            remove_stale_temporaries(jobs, dead_pids=dead_pids)
            raise
        finally:
            drain()
        pool.shutdown(wait=True)
    remove_stale_temporaries(jobs, dead_pids=dead_pids)


def _run_dask(jobs, address, force, on_event, verbose):
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise RadiosityError("--scheduler needs Dask distributed: pip install 'radiosity_usd[dask]'") from None
    try:
        client = Client(address, timeout="20s")
    except (OSError, TimeoutError) as e:
        raise RadiosityError(f"cannot connect to the Dask scheduler at {address}: {e}") from None
    token = hashlib.sha256(f"{time.time()}-{os.getpid()}".encode()).hexdigest()[:8]
    futures = {}
    try:
        for worker, seconds in client.run(warm_worker).items():
            on_event(("warm", worker, seconds))
        for job in jobs:
            key = f"radiosity-usd-batch-{token}-{job.index}"
            futures[client.submit(run_job, job, force, key=key, pure=False)] = job
        on_event(("submitted", len(futures), address))
        for fut in as_completed(list(futures)):
            job = futures.pop(fut)
            try:
                rec = fut.result()
            except Exception as e:  # noqa: BLE001  (KilledWorker, lost connection: reported per job)
                rec = _failed(job, f"{type(e).__name__}: {str(e).strip().splitlines()[0] if str(e).strip() else ''}",
                              MAX_ATTEMPTS)
            rec["worker"] = rec.get("worker")
            on_event(("done", rec))
            yield rec
    finally:
        if futures:
            with contextlib.suppress(Exception):
                client.cancel(list(futures))
        with contextlib.suppress(Exception):
            client.close()
        remove_stale_temporaries(jobs)


def run_batch(config: BatchConfig | str, *, workers: int | None = None, scheduler: str | None = None,
              force: bool = False, verbose: bool = False, on_event=None,
              threads_per_worker: int | None = None) -> dict:
    """Run every job of ``config`` and return the report (see :func:`report`).

    ``workers``: local worker processes (default: the CPU count, at most the job
    count; 0 runs the jobs in this process); ``scheduler``: a Dask distributed
    scheduler address instead.  ``threads_per_worker``: numba threads of each
    local worker (default: CPU count / workers, at least 1).

    ``on_event(event)`` receives ``("warm", worker, seconds)``, ``("start", index,
    pid, attempt)``, ``("shot", index, shot, residual)`` (``verbose``),
    ``("retry", index, attempt, reason)``, ``("submitted", n, address)`` (Dask),
    ``("done", record)`` and, about every
    0.2 s while local workers run, ``("tick",)``.  Ctrl-C raises
    :class:`Interrupted` with the partial report."""
    if isinstance(config, (str, os.PathLike)):
        config = load_config(config)
    jobs = list(config.jobs)
    if workers is None:
        workers = max(1, min(os.cpu_count() or 1, len(jobs)))
    if workers < 0:
        raise SchemaError(f"--workers must be >= 0, got {workers}")
    on_event = on_event or (lambda ev: None)
    remove_stale_temporaries(jobs)
    t0 = time.perf_counter()
    started = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    records = {}
    executor = "dask" if scheduler else ("inline" if workers == 0 else "local")
    meta = {"config": config.path, "executor": executor, "scheduler": scheduler,
            "workers": None if scheduler else workers, "force": force, "started": started}
    if threads_per_worker is None:
        threads_per_worker = max(1, (os.cpu_count() or 1) // max(1, workers))
    runner = None
    try:
        todo = jobs
        if not force:
            # up-to-date jobs are settled here, so no worker is started (or warmed) for them
            todo = []
            for job in jobs:
                rec = run_job(job, force=False, check_only=True)
                if rec is None:
                    todo.append(job)
                else:
                    records[job.index] = rec
                    on_event(("done", rec))
        if todo:
            if scheduler:
                runner = _run_dask(todo, scheduler, force, on_event, verbose)
            elif workers == 0:
                runner = _run_inline(todo, force, on_event, verbose)
            else:
                runner = _run_local(todo, workers, force, on_event, verbose, threads_per_worker)
            for rec in runner:
                records[rec["index"]] = rec
    except KeyboardInterrupt:
        if runner is not None:
            runner.close()
        for job in jobs:
            records.setdefault(job.index, _cancelled(job, "interrupted"))
        raise Interrupted(report(jobs, records, meta, time.perf_counter() - t0)) from None
    return report(jobs, records, meta, time.perf_counter() - t0)


def report(jobs, records: dict, meta: dict, seconds: float) -> dict:
    """The machine-readable report: every job with status, time, vertices, shots, residual, output."""
    rows = [records.get(j.index) or _cancelled(j, "not run") for j in jobs]
    counts = {s: sum(r["status"] == s for r in rows) for s in (BAKED, SKIPPED, FAILED, CANCELLED)}
    return {"radiosity_usd_batch": 1, **meta, "time_s": seconds, "jobs_total": len(rows), "counts": counts,
            "ok": counts[FAILED] == 0 and counts[CANCELLED] == 0, "jobs": rows}


def write_report(rep: dict, path) -> str:
    """Write ``rep`` as JSON to ``path`` atomically (temporary file + rename)."""
    path = os.path.abspath(os.fspath(path))
    directory = os.path.dirname(path)
    try:
        os.makedirs(directory, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.tmp-", dir=directory)
    except OSError as e:
        raise OutputError(f"{path}: cannot write the report ({e.strerror})") from None
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(rep, f, indent=1, default=float)
            f.write("\n")
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.remove(tmp)
        raise
    return path


__all__ = ["BatchConfig", "Interrupted", "Job", "load_config", "run_batch", "run_job", "up_to_date",
           "write_report", "warm_worker"]
