"""Stability under random scenes (hypothesis), interrupts (SIGINT, SIGTERM) and a
bounded fuzz of the reader over mutated sample files."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings as hsettings, strategies as st

from radiosity_usd.scene import scene_from_polygons
from radiosity_usd.settings import Settings
from radiosity_usd.solve import solve

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "samples"


# ----------------------------------------------------------------------------- random scenes
def _quad(centre, u, v):
    c, u, v = map(np.asarray, (centre, u, v))
    return [c - u - v, c + u - v, c + u + v, c - u + v]

def _sigint_default():
    """In a child that a test interrupts: Ctrl-C as at a terminal, also when the test run
    itself was started with SIGINT ignored (``nohup``, a CI runner, ``cmd &``)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)



@st.composite
def random_scenes(draw):
    """An emitter facing down at the top of a unit box, and 2 to 4 random quads below it."""
    floats = st.floats(-0.45, 0.45, allow_nan=False)
    quads = [_quad((0.0, 0.0, 0.6), (0.15, 0, 0), (0, -0.15, 0))]  # the emitter, normal -z
    rho = [0.0]
    for _ in range(draw(st.integers(2, 4))):
        centre = (draw(floats), draw(floats), draw(st.floats(-0.4, 0.4)))
        a = draw(st.floats(0, np.pi))
        b = draw(st.floats(0, np.pi))
        u = 0.05 + draw(st.floats(0, 0.2))
        v = 0.05 + draw(st.floats(0, 0.2))
        du = np.array([np.cos(a), np.sin(a), 0.0])
        dv = np.array([-np.sin(a) * np.cos(b), np.cos(a) * np.cos(b), np.sin(b)])
        quads.append(_quad(centre, u * du, v * dv))
        rho.append(draw(st.floats(0.0, 0.9)))
    points = np.array([p for q in quads for p in q])
    faces = [list(range(4 * i, 4 * i + 4)) for i in range(len(quads))]
    emission = [(1.0, 1.0, 1.0)] + [(0.0, 0.0, 0.0)] * (len(quads) - 1)
    return points, faces, np.repeat(np.array(rho)[:, None], 3, axis=1), np.array(emission)


def _solve(points, faces, rho, emission, double_sided=True, scale=1.0):
    scene = scene_from_polygons(points, faces, reflectance=rho, emission=emission, double_sided=double_sided)
    return scene, solve(scene, Settings(max_edge=0.12 * scale, tolerance=1e-4))


PROPERTY_SETTINGS = hsettings(max_examples=12, deadline=None, derandomize=True,
                              suppress_health_check=[HealthCheck.too_slow])


@PROPERTY_SETTINGS
@given(random_scenes())
def test_random_scenes_are_finite_non_negative_and_conserve_energy(scene_data):
    points, faces, rho, emission = scene_data
    scene, sol = _solve(points, faces, rho, emission)
    m, b = sol.mesh, sol.radiosity
    assert np.all(np.isfinite(b)) and np.all(b >= 0)
    # the form factors from a point to disjoint polygons sum to at most 1, so every
    # vertex reflects at most rho_v times the brightest radiosity in the scene ...
    reflected = b - m.vertex_emission
    assert np.all(reflected <= m.vertex_reflectance * b.max() * (1 + 1e-9) + 1e-12)
    # ... and no radiosity exceeds what a closed box of the highest reflectance allows
    e_max = m.vertex_emission.max()
    assert b.max() <= e_max / (1.0 - rho.max()) * (1 + 1e-9)
    # and the total power reflected (element means times areas) stays below emitted * rho / (1 - rho)
    e_mean = b[m.element_vertices].mean(axis=1) - m.element_emission
    reflected_power = float((e_mean @ np.array([0.2126, 0.7152, 0.0722]) * m.element_area).sum())
    emitted_power = float((m.element_emission @ np.array([0.2126, 0.7152, 0.0722]) * m.element_area).sum())
    assert reflected_power <= emitted_power * rho.max() / (1.0 - rho.max()) * 1.05 + 1e-12


@PROPERTY_SETTINGS
@given(random_scenes(), st.floats(0.01, 100.0), st.integers(0, 2**31 - 1))
def test_random_scenes_are_invariant_under_rigid_motion_and_uniform_scale(scene_data, scale, seed):
    points, faces, rho, emission = scene_data
    rng = np.random.default_rng(seed)
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))  # a proper random rotation (or reflection: fix the sign below)
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    moved = scale * points @ q.T + rng.uniform(-10, 10, 3)
    _, a = _solve(points, faces, rho, emission)
    _, b = _solve(moved, faces, rho, emission, scale=scale)  # lengths scale with the scene
    assert a.mesh.n_vertices == b.mesh.n_vertices
    top = a.radiosity.max()
    np.testing.assert_allclose(b.radiosity, a.radiosity, rtol=1e-6, atol=1e-9 * top)


@PROPERTY_SETTINGS
@given(random_scenes())
def test_random_scenes_give_bitwise_identical_results_run_to_run(scene_data):
    _, a = _solve(*scene_data)
    _, b = _solve(*scene_data)
    assert np.array_equal(a.radiosity, b.radiosity)


def test_random_scene_results_do_not_depend_on_the_thread_count(tmp_path):
    """1 and 2 numba threads agree within 1e-9 on a random scene (see also
    tests/test_bake.py::test_results_do_not_depend_on_thread_count_or_run on a sample)."""
    rng = np.random.default_rng(7)
    quads = [_quad((0, 0, 0.6), (0.15, 0, 0), (0, -0.15, 0))]
    for _ in range(4):
        c = rng.uniform(-0.4, 0.4, 3)
        quads.append(_quad(c, rng.uniform(0.05, 0.2) * np.array([1.0, 0, 0]), rng.uniform(0.05, 0.2) * np.array([0, 0.6, 0.8])))
    np.save(tmp_path / "points.npy", np.array([p for q in quads for p in q]))
    script = (
        "import sys, numpy as np\n"
        "from radiosity_usd.scene import scene_from_polygons\n"
        "from radiosity_usd import Settings\nfrom radiosity_usd.solve import solve\n"
        "p = np.load(sys.argv[1]); n = len(p) // 4\n"
        "rho = np.full((n, 3), 0.6); rho[0] = 0\n"
        "e = np.zeros((n, 3)); e[0] = 1\n"
        "s = scene_from_polygons(p, [list(range(4*i, 4*i+4)) for i in range(n)], reflectance=rho, emission=e,"
        " double_sided=True)\n"
        "np.save(sys.argv[2], solve(s, Settings(max_edge=0.05, tolerance=1e-5)).radiosity)\n"
    )
    out = []
    for threads in ("1", "2"):
        npy = tmp_path / f"b{threads}.npy"
        env = dict(os.environ, NUMBA_NUM_THREADS=threads)
        subprocess.run([sys.executable, "-c", script, str(tmp_path / "points.npy"), str(npy)], check=True, env=env,
                       capture_output=True, cwd=ROOT)
        out.append(np.load(npy))
    assert out[0].size > 300
    np.testing.assert_allclose(out[1], out[0], rtol=1e-9, atol=1e-12 * out[0].max())


# ----------------------------------------------------------------------------- interrupts
def _bake_cmd(out: Path):
    # about 4 s here: 2 s of start-up, then meshing 11k vertices, shooting and writing
    return [sys.executable, "-m", "radiosity_usd.cli", "bake", str(SAMPLES / "emitter_blocker.usda"), "-o", str(out),
            "--max-edge", "0.05", "-q"]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_an_interrupted_bake_leaves_no_partial_output(tmp_path, sig):
    from radiosity_usd.io.usd_writer import validate_output

    out = tmp_path / "full.usda"
    for _ in range(2):  # the second run is timed: the first may compile the kernels into the cache
        t0 = time.perf_counter()
        subprocess.run(_bake_cmd(out), check=True, cwd=ROOT, capture_output=True)
        full = time.perf_counter() - t0
    assert out.exists()
    seen = {"absent": 0, "complete": 0}
    for k, frac in enumerate((0.15, 0.4, 0.6, 0.75, 0.85, 0.92, 0.97)):
        target = tmp_path / f"cut{k}.usda"
        proc = subprocess.Popen(_bake_cmd(target), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, preexec_fn=_sigint_default)
        time.sleep(frac * full)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=120)
        if target.exists():
            seen["complete"] += 1
            assert validate_output(str(target)) == []
        else:
            seen["absent"] += 1
            # 130/143: the CLI's own handlers; -2/-15: the signal came before they were installed
            assert proc.returncode in (130, 143, -signal.SIGINT, -signal.SIGTERM), err
        assert not list(tmp_path.glob(".*tmp*")), "a temporary file was left behind"
    assert seen["absent"] >= 1, seen  # the signal did land during the bake


def test_a_signal_during_start_up_is_raised_once_the_imports_are_done():
    """Within ``held`` a signal is recorded, not raised (an interrupt inside pxr's
    C++ module loader leaves pxr half initialised), and raised when the block ends."""
    from radiosity_usd import interrupts

    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    reached_end = False
    with pytest.raises(interrupts.Terminated):
        with interrupts.held():
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.05)
            reached_end = True
    assert reached_end
    with pytest.raises(KeyboardInterrupt) as info:
        with interrupts.held():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)
    assert not isinstance(info.value, interrupts.Terminated)
    # handlers restored: whatever they were (SIG_IGN when the run was started with SIGINT ignored)
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before


def test_ctrl_c_at_any_moment_of_start_up_stops_the_bake(tmp_path):
    """Ctrl-C at any moment of start-up (imports of numpy, numba, pxr; numba cache
    loading) and of the early bake stops it with the interrupt's code: never a
    swallowed interrupt (a bake that goes on to exit 0) nor a traceback from a
    half-loaded pxr. Without the guard of radiosity_usd/interrupts.py both happen
    at some of these moments."""
    from radiosity_usd.io.usd_writer import validate_output

    out = tmp_path / "full.usda"
    for _ in range(2):  # the second run is timed: the first may compile the kernels into the cache
        t0 = time.perf_counter()
        subprocess.run(_bake_cmd(out), check=True, cwd=ROOT, capture_output=True)
        full = time.perf_counter() - t0
    for k, frac in enumerate(np.linspace(0.03, 0.7, 14)):
        target = tmp_path / f"cut{k}.usda"
        proc = subprocess.Popen(_bake_cmd(target), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, preexec_fn=_sigint_default)
        time.sleep(frac * full)
        sent = time.time()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
        text = err.decode(errors="replace")
        # a bake faster than the timed one may have written its output before the signal
        # came (seen once at 0.7 of the timed run): exit 0 is right then, and only then
        done_before = target.exists() and target.stat().st_mtime <= sent
        assert proc.returncode in (130, -signal.SIGINT) or (proc.returncode == 0 and done_before), (
            round(frac * full, 2), proc.returncode, text)
        assert "TypeError" not in text and "Error loading lib" not in text, text
        if target.exists():  # the signal came after the write: the file must be whole
            assert validate_output(str(target)) == []


# ----------------------------------------------------------------------------- fuzzing the reader
FUZZ_CHILD = r"""
import json, random, re, sys, traceback
from pathlib import Path
from radiosity_usd.errors import RadiosityError
from radiosity_usd.io.usd_reader import read_stage
from radiosity_usd.settings import Settings
from radiosity_usd.solve import solve

files, n, seed, tmp = sys.argv[1].split(","), int(sys.argv[2]), int(sys.argv[3]), Path(sys.argv[4])
rng = random.Random(seed)
NUMBER = re.compile(r"-?\d+(\.\d+)?(e[-+]?\d+)?")
REPLACEMENTS = ["nan", "inf", "-inf", "-1", "0", "1e30", "-1e30", "99999999", "2147483648", "0.5", "1.5", "(", ""]

def mutate(text):
    lines = text.splitlines(keepends=True)
    kind = rng.randrange(7)
    if kind == 0:  # a number replaced
        hits = list(NUMBER.finditer(text))
        if hits:
            m = rng.choice(hits)
            return text[: m.start()] + rng.choice(REPLACEMENTS) + text[m.end():], "number"
    if kind == 1 and len(lines) > 3:
        del lines[rng.randrange(1, len(lines))]
        return "".join(lines), "delete line"
    if kind == 2 and len(lines) > 3:
        i = rng.randrange(1, len(lines))
        lines.insert(i, lines[i])
        return "".join(lines), "duplicate line"
    if kind == 3 and len(lines) > 3:
        i, j = rng.randrange(1, len(lines)), rng.randrange(1, len(lines))
        lines[i], lines[j] = lines[j], lines[i]
        return "".join(lines), "swap lines"
    if kind == 4:
        return text[: rng.randrange(len(text))], "truncate"
    if kind == 5:
        i = rng.randrange(len(text))
        return text[:i] + chr(rng.randrange(32, 127)) + text[i + 1:], "byte"
    words = ["Mesh", "Xform", "Material", "Shader", "RectLight", "float3[]", "int[]", "point3f[]", "token", "over", "def"]
    w = rng.choice(words)
    hits = [m.start() for m in re.finditer(re.escape(w), text)]
    if hits:
        i = rng.choice(hits)
        return text[:i] + rng.choice(words) + text[i + len(w):], "token"
    return text + "\n}", "append"

results = {"ok": 0, "error": 0, "crash": []}
for k in range(n):
    src = Path(rng.choice(files))
    text, how = mutate(src.read_text())
    path = tmp / f"m{k}.usda"
    path.write_text(text)
    try:
        scene = read_stage(path)
        if scene.meshes:
            solve(scene, Settings(max_edge=scene.scene_diagonal() / 4 or 1.0, max_shots=2))
        results["ok"] += 1
    except RadiosityError as e:
        msg = str(e)
        if "\n" in msg or not msg:
            results["crash"].append({"case": k, "file": src.name, "how": how, "error": "multi-line: " + msg})
        results["error"] += 1
    except Exception:
        results["crash"].append({"case": k, "file": src.name, "how": how, "error": traceback.format_exc(limit=3)})
    print(json.dumps({"done": k}), flush=True)
print(json.dumps(results))
"""


def test_fuzzed_samples_give_a_scene_or_a_clear_error_never_a_crash(tmp_path):
    files = [SAMPLES / f for f in ("parallel_squares.usda", "emitter_blocker.usda", "furnace_box.usda",
                                   "box_under_light.usda", "cornell_box.usda")]
    proc = subprocess.run([sys.executable, "-c", FUZZ_CHILD, ",".join(map(str, files)), "120", "20261213",
                           str(tmp_path)], capture_output=True, text=True, cwd=ROOT, timeout=600)
    lines = proc.stdout.strip().splitlines()
    assert proc.returncode == 0, f"the reader process died ({proc.returncode}) after {lines[-1:]}: {proc.stderr[-2000:]}"
    results = json.loads(lines[-1])
    assert results["crash"] == [], results["crash"][:3]
    assert results["ok"] > 10 and results["error"] > 10  # both outcomes were exercised
