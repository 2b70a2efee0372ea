"""The default bake against stored values of an independent renderer (Radiance), on scenes
shaped like users' files (``benchmarks/reference_scenes.py``, ``samples/furniture_room.usda``).

The values were computed by ``python benchmarks/accuracy.py --store`` and are kept in
``tests/data/references/``, so this needs no renderer.  The bounds are the errors measured
today (``docs/accuracy.md``) with a margin for the reference's own noise:
they say where the solver is today, and fail when it gets worse.  The accuracy issue's
targets (mean <= 1 %, p95 <= 3 %) are met on the box and the Cornell box, not yet on the
furniture room.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

import accuracy  # noqa: E402
from radiosity_usd.io.usd_reader import read_stage  # noqa: E402
from radiosity_usd.scene import LUMINANCE  # noqa: E402
from radiosity_usd.settings import Settings  # noqa: E402
from radiosity_usd.solve import solve  # noqa: E402

STORE = accuracy.STORE

#: (mean, p95) relative error of the default bake (docs/accuracy.md): box 0.92 %, 2.5 %;
#: Cornell 0.93 %, 2.4 %; furniture room 2.4 %, 6.3 %, against the values stored at the
#: sample points of the commit after e6049ff (the sample points at corners); before, against
#: the values stored with c93a30f's points: 0.92 %, 2.2 %; 0.99 %, 2.6 %; 2.9 %, 8.7 % with
#: the leaves' linear field; 3.5 %, 14.4 %; 2.0 %, 8.8 %; 3.1 %, 9.1 % with the contact
#: lines; 3.9 %, 14.2 %; 3.2 %, 15.5 %; 7.5 %, 29 % before them), plus 15 % and a little
#: for noise
BOUNDS = {"box_on_floor": (0.011, 0.029), "cornell_premeshed": (0.011, 0.028), "furniture_room": (0.028, 0.073)}

pytestmark = pytest.mark.slow


def _errors(name, scene, settings):
    """(solution, relative errors at the lit stored points) of a bake of ``scene``."""
    ref = np.load(STORE / f"{name}.npz")
    sol = solve(scene, settings)
    v = accuracy.stored_vertices(sol.mesh, ref["points"], ref["faces"])
    near = accuracy.near_lights(scene, ref["points"])
    _lit, rel = accuracy.errors(sol.radiosity[v], ref["radiosity"], 0.05, keep=~near)
    return sol, rel


@pytest.mark.parametrize("name", sorted(BOUNDS))
def test_halving_the_max_edge_lowers_the_error(name, tmp_path):
    """Half the default max edge bakes in two levels (the bounced light on the default
    edge's mesh); it is closer to the independent reference than the default bake
    (docs/accuracy.md: box 0.92 -> 0.80 %, Cornell 0.93 -> 0.92 %, furniture room 2.38 ->
    2.17 %; with uniform coarse elements it was 2.07, 1.30 and 2.78 %)."""
    scene = read_stage(accuracy.scene_file(name, tmp_path))
    edge = Settings().resolved(scene).max_edge
    _, rel_default = _errors(name, scene, Settings())
    half, rel_half = _errors(name, scene, Settings(max_edge=0.5 * edge))
    assert half.stats.get("two_level")
    assert rel_half.mean() < rel_default.mean(), (rel_half.mean(), rel_default.mean())


@pytest.mark.parametrize("name", sorted(BOUNDS))
def test_the_default_bake_is_no_worse_than_when_the_reference_was_stored(name, tmp_path):
    ref = np.load(STORE / f"{name}.npz")
    scene = read_stage(accuracy.scene_file(name, tmp_path))
    sol = solve(scene, Settings())
    # the same points: where the reference was computed, or (a point on a contact line, cut
    # since) its lit copy a hair beside it (accuracy.stored_vertices)
    v = accuracy.stored_vertices(sol.mesh, ref["points"], ref["faces"])
    assert np.all(np.linalg.norm(sol.mesh.vertex_sample[v] - ref["points"], axis=1) <= 1e-4 * 16)
    assert np.mean(sol.mesh.vertex_face[v] == ref["faces"]) > 0.98
    near = accuracy.near_lights(scene, ref["points"])  # where the reference is wrong
    lit, rel = accuracy.errors(sol.radiosity[v], ref["radiosity"], 0.05, keep=~near)
    lr = ref["radiosity"] @ LUMINANCE
    spread = (ref["standard_error"] @ LUMINANCE)[lit] / lr[lit]
    assert spread.mean() < 0.02  # the stored reference is precise enough to tell
    mean, p95 = BOUNDS[name]
    assert rel.mean() <= mean, rel.mean()
    assert np.percentile(rel, 95) <= p95, np.percentile(rel, 95)


def test_every_stored_reference_has_a_bound():
    assert sorted(p.stem for p in STORE.glob("*.npz")) == sorted(BOUNDS)
