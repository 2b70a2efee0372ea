"""``radiosity-usd batch``: configuration, skip/force, failure isolation, killed workers,
Ctrl-C, progress display, and a real Dask cluster (scheduler + two workers on loopback)."""

from __future__ import annotations

import io
import json
import os
import pathlib
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from pxr import Usd, UsdGeom

from radiosity_usd import batch
from radiosity_usd.api import bake
from radiosity_usd.cli import main
from radiosity_usd.errors import SchemaError
from radiosity_usd.io.provenance import check_bake
from radiosity_usd.cli.progress import BakeProgress, BatchProgress, residual_fraction

SAMPLES = pathlib.Path(__file__).resolve().parents[1] / "samples"
#: small samples; max_edge 0.5 m keeps each bake well under a second here
SMALL = ("cornell_box", "furnace_box", "parallel_squares", "emitter_blocker", "chair_under_light")
COARSE = 0.5


def _sigint_default():
    """In a child that a test interrupts: Ctrl-C as at a terminal, also when the test run
    itself was started with SIGINT ignored (``nohup``, a CI runner, ``cmd &``)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)



def _copy_samples(dest: pathlib.Path, names=SMALL) -> list[pathlib.Path]:
    dest.mkdir(parents=True, exist_ok=True)
    return [pathlib.Path(shutil.copy(SAMPLES / f"{n}.usda", dest / f"{n}.usda")) for n in names]


def _bad_input(dest: pathlib.Path) -> pathlib.Path:
    """The Cornell box with a white reflectance of 1.5: the reader rejects /CornellBox/Geometry/floor."""
    text = (SAMPLES / "cornell_box.usda").read_text()
    old = "color3f inputs:diffuseColor = (0.73626, 0.73673, 0.7377)"
    assert old in text
    p = dest / "bad_box.usda"
    p.write_text(text.replace(old, "color3f inputs:diffuseColor = (1.5, 0.73673, 0.7377)"))
    return p


def _write_config(path: pathlib.Path, body: str) -> pathlib.Path:
    path.write_text(body)
    return path


def _radiance(path) -> dict:
    """``{prim path: (V, 3) radiance}`` of every baked mesh of a bake."""
    stage = Usd.Stage.Open(str(path))
    out = {}
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.Mesh):
            a = prim.GetAttribute("primvars:radiosity:radiance")
            if a and a.HasAuthoredValue():
                out[str(prim.GetPath())] = np.asarray(a.Get(), dtype=np.float64)
    assert out, f"{path}: no baked radiance"
    return out


def _assert_same_bake(a, b, rtol=1e-9):
    ra, rb = _radiance(a), _radiance(b)
    assert ra.keys() == rb.keys()
    for k in ra:
        assert ra[k].shape == rb[k].shape, k
        np.testing.assert_allclose(ra[k], rb[k], rtol=rtol, atol=1e-12 * max(1.0, float(np.abs(rb[k]).max())), err_msg=k)


def _temporaries(directory) -> list[str]:
    return sorted(n for n in os.listdir(directory) if ".tmp-" in n)


# ------------------------------------------------------------------ configuration
def test_config_expands_globs_overrides_and_frames(tmp_path):
    _copy_samples(tmp_path / "in")
    cfg = _write_config(tmp_path / "b.toml", f"""
inputs = ["in/*.usda"]
exclude = ["emitter_*"]
output = "out/{{stem}}_{{frame:03}}.usda"
frames = "1:3"
[settings]
maxEdge = {COARSE}
tolerance = 0.01
[[override]]
match = "cornell_box.usda"
frames = [2.5]
[override.settings]
max_edge = 0.25
""")
    jobs = batch.load_config(cfg).jobs
    inputs = sorted({os.path.basename(j.input) for j in jobs})
    assert inputs == sorted(f"{n}.usda" for n in SMALL if n != "emitter_blocker")
    cornell = [j for j in jobs if j.input.endswith("cornell_box.usda")]
    assert [j.time_code for j in cornell] == [2.5]
    assert cornell[0].overrides == {"max_edge": 0.25, "tolerance": 0.01}
    assert cornell[0].output == str(tmp_path / "out" / "cornell_box_2.5.usda")
    furnace = [j for j in jobs if j.input.endswith("furnace_box.usda")]
    assert [j.time_code for j in furnace] == [1.0, 2.0, 3.0]
    assert [os.path.basename(j.output) for j in furnace] == ["furnace_box_001.usda", "furnace_box_002.usda",
                                                              "furnace_box_003.usda"]
    assert furnace[0].overrides == {"max_edge": COARSE, "tolerance": 0.01}
    assert len({j.output for j in jobs}) == len(jobs)


def test_frame_range_without_frame_placeholder_is_one_job_with_time_samples(tmp_path):
    _copy_samples(tmp_path / "in", ("parallel_squares",))
    body = ('inputs = "in/parallel_squares.usda"\noutput = "out/{stem}.usda"\nframes = "FRAMES"\n'
            f'[settings]\nmaxEdge = {COARSE}\n')
    cfg = _write_config(tmp_path / "b.toml", body.replace("FRAMES", "1:2"))
    jobs = batch.load_config(cfg).jobs
    assert len(jobs) == 1 and jobs[0].frames == [1.0, 2.0] and jobs[0].time_code is None
    rep = batch.run_batch(cfg, workers=0)
    assert rep["ok"] and rep["jobs"][0]["status"] == "baked" and rep["jobs"][0]["frames"] == [1.0, 2.0]
    stage = Usd.Stage.Open(str(tmp_path / "out" / "parallel_squares.usda"))
    samples = set()
    for prim in stage.Traverse():
        a = prim.GetAttribute("primvars:radiosity:radiance")
        if a and a.HasAuthoredValue():
            samples.update(a.GetTimeSamples())
    assert samples == {1.0, 2.0}
    assert batch.run_batch(cfg, workers=0)["counts"]["skipped"] == 1
    _write_config(cfg, body.replace("FRAMES", "1:3"))  # another range: baked again
    assert batch.run_batch(cfg, workers=0)["counts"]["baked"] == 1


@pytest.mark.parametrize("body, words", [
    ('inputs = ["in/*.usda"]\noutput = "o/{stem}.usda"\nworkers = 2\n', ["unknown key", "workers"]),
    ('inputs = ["in/*.usda"]\noutput = "o/{stem}.usda"\n[settings]\nmaxEdj = 0.1\n', ["unknown setting", "maxEdj"]),
    ('inputs = ["in/*.usda"]\noutput = "o/{stem}.usda"\n[settings]\nmaxEdge = -1.0\n', ["maxEdge", "positive length"]),
    ('inputs = ["in/*.usda"]\noutput = "o/{stem}.usda"\n[settings]\ntolerance = "low"\n', ["tolerance", "number"]),
    ('inputs = ["in/none_*.usda"]\noutput = "o/{stem}.usda"\n', ["matches no files"]),
    ('inputs = ["in/*.usda"]\noutput = "o/same.usda"\n', ["would both write"]),
    ('inputs = ["in/*.usda"]\noutput = "o/{stem}.usda"\nframes = "5:1"\n', ["frames", "A <= B"]),
    ('inputs = ["in/*.usda"]\noutput = "o/{stem}_{shot}.usda"\n', ["unknown placeholder", "{shot}"]),
    ('inputs = ["in/*.usda"]\noutput = "o/{stem}.usda"\n[[override]]\nmatch = "zzz*"\n', ["override[0]", "selects none"]),
    ('inputs = ["in/*.usda"\noutput = 3\n', ["not valid TOML"]),
    ('output = "o/{stem}.usda"\n', ["missing 'inputs'"]),
])
def test_config_errors_are_one_line(tmp_path, body, words):
    _copy_samples(tmp_path / "in", ("furnace_box", "parallel_squares"))
    cfg = _write_config(tmp_path / "bad.toml", body)
    with pytest.raises(SchemaError) as e:
        batch.load_config(cfg)
    msg = str(e.value)
    assert "\n" not in msg and "bad.toml" in msg
    for w in words:
        assert w in msg, msg


def test_example_configs_load():
    pipelines = pathlib.Path(__file__).resolve().parents[1] / "pipelines"
    configs = sorted(pipelines.glob("*.toml"))
    assert configs, "pipelines/ has no example configurations"
    for cfg in configs:
        jobs = batch.load_config(cfg).jobs
        assert jobs and all(os.path.isfile(j.input) for j in jobs), cfg


# ------------------------------------------------------------------ skip, force, staleness
def test_batch_equals_single_bakes_then_skips_until_input_or_settings_change(tmp_path):
    inputs = _copy_samples(tmp_path / "in", ("cornell_box", "furnace_box", "parallel_squares"))
    body = f'inputs = ["in/*.usda"]\noutput = "out/{{stem}}.usda"\n[settings]\nmaxEdge = {COARSE}\n'
    cfg = _write_config(tmp_path / "b.toml", body)
    rep = batch.run_batch(cfg, workers=0)
    assert rep["ok"] and rep["counts"]["baked"] == 3
    (tmp_path / "ref").mkdir()
    for p in inputs:  # the batch bakes what a direct call with the same settings bakes
        ref = tmp_path / "ref" / p.name
        bake(str(p), str(ref), overrides={"max_edge": COARSE})
        _assert_same_bake(tmp_path / "out" / p.name, ref)
    for row in rep["jobs"]:
        assert row["status"] == "baked" and row["vertices"] > 0 and row["shots"] >= 1 and row["time_s"] > 0
        assert row["residual"] is not None and os.path.isfile(row["output"])
    mtimes = {p.name: os.stat(tmp_path / "out" / p.name).st_mtime_ns for p in inputs}

    rep = batch.run_batch(cfg, workers=0)  # nothing changed: every job is skipped, no file rewritten
    assert rep["ok"] and rep["counts"] == {"baked": 0, "skipped": 3, "failed": 0, "cancelled": 0}
    assert {p.name: os.stat(tmp_path / "out" / p.name).st_mtime_ns for p in inputs} == mtimes
    # the skipped rows carry the statistics recorded in the bake
    assert all(r["vertices"] > 0 and r["shots"] >= 1 for r in rep["jobs"])

    rep = batch.run_batch(cfg, workers=0, force=True)  # --force redoes them all
    assert rep["counts"]["baked"] == 3
    assert all(os.stat(tmp_path / "out" / p.name).st_mtime_ns != mtimes[p.name] for p in inputs)

    # an input whose content changes is rebaked, the others are not
    furnace = tmp_path / "in" / "furnace_box.usda"
    furnace.write_text(furnace.read_text() + "\n")
    rep = batch.run_batch(cfg, workers=0)
    status = {os.path.basename(r["input"]): r["status"] for r in rep["jobs"]}
    assert status == {"cornell_box.usda": "skipped", "furnace_box.usda": "baked", "parallel_squares.usda": "skipped"}

    # a setting that changes (here for one input only) rebakes that input
    _write_config(cfg, body + '[[override]]\nmatch = "parallel_*"\nsettings = { maxEdge = 0.4 }\n')
    rep = batch.run_batch(cfg, workers=0)
    status = {os.path.basename(r["input"]): r["status"] for r in rep["jobs"]}
    assert status == {"cornell_box.usda": "skipped", "furnace_box.usda": "skipped", "parallel_squares.usda": "baked"}
    assert check_bake(tmp_path / "out" / "parallel_squares.usda") == []


def test_failing_input_is_reported_and_the_rest_go_on(tmp_path, capsys):
    _copy_samples(tmp_path / "in", ("furnace_box", "parallel_squares"))
    _bad_input(tmp_path / "in")
    cfg = _write_config(tmp_path / "b.toml", f"""
inputs = ["in/*.usda", "in/missing.usda"]
output = "out/{{stem}}_baked.usda"
[settings]
maxEdge = {COARSE}
""")
    report_path = tmp_path / "reports" / "r.json"
    rc = main(["batch", str(cfg), "--workers", "0", "--json", "--report", str(report_path)])
    out, err = capsys.readouterr()
    assert rc == 1
    rep = json.loads(out)
    assert json.loads(report_path.read_text()) == rep
    rows = {os.path.basename(r["input"]): r for r in rep["jobs"]}
    assert rows["furnace_box.usda"]["status"] == rows["parallel_squares.usda"]["status"] == "baked"
    bad = rows["bad_box.usda"]
    assert bad["status"] == "failed" and bad["prim"] == "/CornellBox/Geometry/floor" and "reflectance" in bad["error"]
    missing = rows["missing.usda"]
    assert missing["status"] == "failed" and "no such file" in missing["error"] and missing["prim"] is None
    assert not os.path.exists(bad["output"]) and not os.path.exists(missing["output"])
    for key in ("status", "time_s", "vertices", "shots", "residual", "output"):
        assert all(key in r for r in rep["jobs"])
    assert rep["counts"] == {"baked": 2, "skipped": 0, "failed": 2, "cancelled": 0} and rep["ok"] is False
    # --json: plain progress lines on stderr, one per finished job, no terminal redrawing
    lines = err.splitlines()
    assert "\r" not in err and len(lines) == 4
    assert sum(" failed " in ln for ln in lines) == 2 and sum(" baked " in ln for ln in lines) == 2

    # the good ones are up to date now; fixing nothing, a rerun only retries the failures
    rc = main(["batch", str(cfg), "--workers", "0", "--json"])
    rep = json.loads(capsys.readouterr().out)
    assert rc == 1 and rep["counts"] == {"baked": 0, "skipped": 2, "failed": 2, "cancelled": 0}


def test_all_good_exit_code_zero(tmp_path, capsys):
    _copy_samples(tmp_path / "in", ("parallel_squares",))
    cfg = _write_config(tmp_path / "b.toml", f'inputs = "in/parallel_squares.usda"\noutput = "o/{{stem}}.usda"\n'
                                              f'[settings]\nmaxEdge = {COARSE}\n')
    assert main(["batch", str(cfg), "--workers", "0"]) == 0
    assert "baked 1" in capsys.readouterr().out
    assert main(["batch", str(cfg), "--workers", "1", "--scheduler", "tcp://127.0.0.1:1"]) == 1
    assert "not both" in capsys.readouterr().err


# ------------------------------------------------------------------ local workers: killed worker, Ctrl-C
def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_killed_worker_job_is_retried_and_no_partial_file_remains(tmp_path):
    _copy_samples(tmp_path / "in", ("cornell_box", "furnace_box", "parallel_squares"))
    cfg = _write_config(tmp_path / "b.toml", f"""
inputs = ["in/*.usda"]
output = "out/{{stem}}.usda"
[settings]
maxEdge = {COARSE}
[[override]]
match = "cornell_box.usda"
settings = {{ maxEdge = 0.03 }}
""")
    # the Cornell job must outlast the kill 0.3 s after its start: about 2 s at 3 cm on the
    # 2026-12-14 machine (at 5 cm it took 0.4 s, and sometimes finished before the kill)
    jobs = batch.load_config(cfg).jobs
    target = next(j for j in jobs if j.input.endswith("cornell_box.usda"))
    # a temporary file as the atomic writer leaves it when its process is killed mid-write
    (tmp_path / "out").mkdir()
    stale = tmp_path / "out" / f".cornell_box.tmp-{_dead_pid()}-0badc0de.usda"
    stale.write_text("#usda 1.0\n(partial")
    killed = []

    def on_event(ev):
        if ev[0] == "start" and ev[1] == target.index and not killed:
            time.sleep(0.3)  # let it get into the bake
            os.kill(ev[2], signal.SIGKILL)
            killed.append(ev[2])

    rep = batch.run_batch(cfg, workers=2, on_event=on_event)
    assert killed, "the target job never started"
    rows = {os.path.basename(r["input"]): r for r in rep["jobs"]}
    assert rows["cornell_box.usda"]["status"] == "baked" and rows["cornell_box.usda"]["attempts"] == 2
    assert rows["cornell_box.usda"]["worker"].split(":")[-1] != str(killed[0])
    assert rep["ok"] and rep["counts"]["baked"] == 3
    assert _temporaries(tmp_path / "out") == []
    for r in rep["jobs"]:
        assert check_bake(r["output"]) == []
        assert batch.up_to_date(next(j for j in jobs if j.index == r["index"]))[0]


@pytest.mark.slow
def test_a_job_that_always_kills_its_worker_is_reported_failed(tmp_path):
    _copy_samples(tmp_path / "in", ("cornell_box", "parallel_squares"))
    cfg = _write_config(tmp_path / "b.toml", f"""
inputs = ["in/cornell_box.usda", "in/parallel_squares.usda"]
output = "out/{{stem}}.usda"
[settings]
maxEdge = 0.012
[[override]]
match = "parallel_squares.usda"
settings = {{ maxEdge = {COARSE} }}
""")
    # the Cornell box at 1.2 cm takes many seconds, so the kill 0.3 s after each start always lands mid-job
    kills = []

    def on_event(ev):  # every attempt at the Cornell box dies with its worker
        if ev[0] == "start" and ev[1] == 0:
            time.sleep(0.3)
            os.kill(ev[2], signal.SIGKILL)
            kills.append(ev[2])

    rep = batch.run_batch(cfg, workers=1, on_event=on_event)
    rows = {os.path.basename(r["input"]): r for r in rep["jobs"]}
    assert len(kills) == batch.MAX_ATTEMPTS
    bad = rows["cornell_box.usda"]
    assert bad["status"] == "failed" and bad["attempts"] == batch.MAX_ATTEMPTS and "worker process died" in bad["error"]
    assert rows["parallel_squares.usda"]["status"] == "baked"
    assert not rep["ok"] and sorted(os.listdir(tmp_path / "out")) == ["parallel_squares.usda"]


def test_ctrl_c_stops_cleanly_and_the_next_run_resumes(tmp_path):
    _copy_samples(tmp_path / "in", ("cornell_box", "furnace_box", "parallel_squares"))
    cfg = _write_config(tmp_path / "b.toml", f"""
inputs = ["in/parallel_squares.usda", "in/cornell_box.usda", "in/furnace_box.usda"]
output = "out/{{stem}}.usda"
[settings]
maxEdge = {COARSE}
[[override]]
match = "cornell_box.usda"
settings = {{ maxEdge = 0.03 }}
""")
    # the Cornell job takes about 2 s (the 2026-12-14 machine; 0.4 s at 0.05 m, which a fast
    # machine could finish between its "start" line, drained every 0.2 s, and the signal)
    report = tmp_path / "r.json"
    proc = subprocess.Popen([sys.executable, "-m", "radiosity_usd.cli", "batch", str(cfg), "--workers", "1",
                             "--verbose", "--report", str(report)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=_sigint_default)
    lines = []
    try:
        for line in proc.stderr:  # not a terminal: plain lines; wait for the slow job to start
            lines.append(line)
            if line.startswith("start job 1 "):
                break
        time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        _, rest = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, "".join(lines) + rest
    assert "interrupted" in rest
    rep = json.loads(report.read_text())
    status = {os.path.basename(r["input"]): r["status"] for r in rep["jobs"]}
    assert status["parallel_squares.usda"] == "baked"
    assert status["cornell_box.usda"] == status["furnace_box.usda"] == "cancelled"
    out = tmp_path / "out"
    assert sorted(os.listdir(out)) == ["parallel_squares.usda"]  # no partial or temporary file

    rep = batch.run_batch(cfg, workers=0)  # the next run picks up where this one stopped
    status = {os.path.basename(r["input"]): r["status"] for r in rep["jobs"]}
    assert status == {"parallel_squares.usda": "skipped", "cornell_box.usda": "baked", "furnace_box.usda": "baked"}


# ------------------------------------------------------------------ progress display
class _Terminal(io.StringIO):
    def isatty(self):
        return True


def test_residual_fraction_is_log_scale():
    assert residual_fraction(1.0, 1e-3) == 0.0
    assert residual_fraction(1e-3, 1e-3) == 1.0
    assert residual_fraction(1e-5, 1e-3) == 1.0
    assert residual_fraction(10 ** -1.5, 1e-3) == pytest.approx(0.5)


def test_bake_progress_bar_on_terminal_and_lines_elsewhere():
    term = _Terminal()
    p = BakeProgress(tolerance=1e-2, mode="bar", stream=term)
    p.bar.min_interval = 0.0
    for shot, r in enumerate([0.5, 0.1, 0.01], start=1):
        p(shot, r)
    p.close()
    text = term.getvalue()
    assert "\r[" in text and "shot 3" in text and "residual 1.00e-02" in text
    assert "[" + "#" * p.bar.width + "]" in text  # full at the tolerance
    assert text.endswith("\r") and "\n" not in text  # cleared, nothing left on the line

    plain = io.StringIO()
    q = BakeProgress(tolerance=1e-2, mode="lines", stream=plain)
    q(1, 0.5)
    assert plain.getvalue() == ""  # quiet when not verbose
    q = BakeProgress(tolerance=1e-2, mode="lines", verbose=True, stream=plain)
    q(1, 0.5)
    q(2, 0.25)
    assert plain.getvalue().splitlines() == ["shot 1: residual 5.000e-01", "shot 2: residual 2.500e-01"]


def test_batch_progress_counts_jobs():
    term = _Terminal()
    p = BatchProgress(3, mode="bar", stream=term)
    rec = dict(index=0, input="/x/a.usda", output="/y/a.usda", time_code=None, status="baked", time_s=1.0,
               vertices=10, shots=2, residual=1e-3)
    p(("start", 0, 123, 1))
    p(("done", rec))
    p(("done", dict(rec, index=1, status="failed", error="/A/b: broken", prim="/A/b")))
    p.close()
    text = term.getvalue()
    assert "2/3 jobs" in text and "baked 1" in text and "failed 1" in text
    assert "failed a.usda (/A/b): /A/b: broken\n" in text  # failures printed above the bar


def test_cli_bake_verbose_prints_shots_when_not_a_terminal(tmp_path, capsys):
    src = _copy_samples(tmp_path, ("furnace_box",))[0]
    assert main(["bake", str(src), "-o", str(tmp_path / "o.usda"), "--max-edge", str(COARSE), "--verbose"]) == 0
    err = capsys.readouterr().err
    shots = [ln for ln in err.splitlines() if ln.startswith("shot ")]
    assert shots and "\r" not in err
    assert shots[0].startswith("shot 1: residual ")


# ------------------------------------------------------------------ Dask distributed
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for(predicate, timeout, what):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if predicate():
            return
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture
def dask_cluster(tmp_path):
    """A Dask scheduler and two single-threaded workers on loopback, each its own process."""
    distributed = pytest.importorskip("distributed")
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    logs = tmp_path / "dask-logs"
    logs.mkdir()
    procs = []

    def start(args, name):
        log = open(logs / f"{name}.log", "w")
        procs.append(subprocess.Popen([sys.executable, "-m", "distributed.cli." + args[0], *args[1:]],
                                      stdout=log, stderr=subprocess.STDOUT, start_new_session=True))

    try:
        start(["dask_scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"], "scheduler")
        for i in range(2):
            start(["dask_worker", address, "--host", "127.0.0.1", "--nthreads", "1", "--nworkers", "1",
                   "--no-dashboard", "--local-directory", str(tmp_path / f"worker{i}")], f"worker{i}")
        client = None
        t0 = time.monotonic()
        while client is None:
            try:
                client = distributed.Client(address, timeout="2s")
            except OSError:
                if time.monotonic() - t0 > 60:
                    raise
                time.sleep(0.5)
        _wait_for(lambda: len(client.scheduler_info()["workers"]) == 2, 90, "two Dask workers")
        yield address, client
        client.close()
    finally:
        for p in procs[::-1]:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in procs[::-1]:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


@pytest.mark.slow
def test_dask_cluster_batch_equals_local_and_survives_a_killed_worker(tmp_path, dask_cluster, capsys):
    address, client = dask_cluster
    _copy_samples(tmp_path / "in")
    _bad_input(tmp_path / "in")
    body = f"""
inputs = ["in/*.usda"]
output = "{{out}}/{{{{stem}}}}.usda"
[settings]
maxEdge = {COARSE}
"""
    local = _write_config(tmp_path / "local.toml", body.format(out="local"))
    dask = _write_config(tmp_path / "dask.toml", body.format(out="dask"))
    assert main(["batch", str(local), "--workers", "2", "--json"]) == 1  # the bad input fails, the rest bake
    assert main(["batch", str(dask), "--scheduler", address, "--json"]) == 1
    rep = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rep["executor"] == "dask" and rep["counts"]["baked"] == len(SMALL) and rep["counts"]["failed"] == 1
    bad = next(r for r in rep["jobs"] if r["status"] == "failed")
    assert bad["input"].endswith("bad_box.usda") and bad["prim"] == "/CornellBox/Geometry/floor"
    workers = {r["worker"] for r in rep["jobs"] if r["status"] == "baked"}
    assert len(workers) == 2 and all(str(os.getpid()) not in w for w in workers)  # both workers, not this process
    for name in SMALL:
        _assert_same_bake(tmp_path / "dask" / f"{name}.usda", tmp_path / "local" / f"{name}.usda")

    # a worker killed in the middle of a job: the scheduler moves the job to the other worker
    _copy_samples(tmp_path / "slow", ("cornell_box",))
    slow = _write_config(tmp_path / "slow.toml", 'inputs = "slow/cornell_box.usda"\noutput = "slow_out/{stem}.usda"\n'
                                                 '[settings]\nmaxEdge = 0.02\n')
    # long enough to be killed mid-job: about 8 s at 2 cm on the 2026-12-14 machine (0.8 s at 4 cm)
    result = {}
    th = threading.Thread(target=lambda: result.update(rep=batch.run_batch(slow, scheduler=address)))
    th.start()
    victim = {}

    def running():
        for w, keys in client.processing().items():
            if any(str(k).startswith("radiosity-usd-batch-") for k in keys):
                victim["worker"] = w
                return True
        return False

    _wait_for(running, 60, "the slow job to start on a worker")
    time.sleep(0.5)
    pid = client.run(os.getpid, workers=[victim["worker"]])[victim["worker"]]
    os.kill(pid, signal.SIGKILL)
    th.join(timeout=180)
    assert not th.is_alive()
    row = result["rep"]["jobs"][0]
    assert row["status"] == "baked", row
    assert row["worker"].split(":")[-1] != str(pid)
    assert _temporaries(tmp_path / "slow_out") == []
    assert check_bake(row["output"]) == []
