"""benchmarks/speed_accuracy.py (the chart's sweep) runs, and its Cornell reference is the stored
Radiance values, found at every mesh's input vertices (no renderer needed)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

import accuracy  # noqa: E402
import speed_accuracy  # noqa: E402

from radiosity_usd.settings import Settings  # noqa: E402
from radiosity_usd.solve import solve  # noqa: E402


def test_the_quick_sweep_runs_and_writes_its_json_and_chart(tmp_path):
    out = tmp_path / "sa"
    assert speed_accuracy.main(["--scenes", "squares", "--quick", "-q", "-o", str(out)]) == 0
    data = json.loads(out.with_suffix(".json").read_text())
    assert {r["method"] for r in data["records"]} == {"hybrid", "hemicube", "wallace"}
    assert out.with_suffix(".png").stat().st_size > 0


def test_the_cornell_reference_is_radiance_at_the_input_vertices_of_every_mesh():
    scene, reference = speed_accuracy.cornell_scene(lambda msg: None)
    stored = np.load(ROOT / speed_accuracy.CORNELL_REFERENCE["values"])
    for h in (0.108, 0.054):
        sol = solve(scene, Settings(max_edge=h, tolerance=0.05))
        ref = reference(sol)
        ok = np.isfinite(ref[:, 0])
        assert ok.sum() == len(stored["points"]) == 400
        # the same values, at vertices where they were computed: on the same face, or (a
        # point on a contact line, whose face is now under a block) on a coplanar one
        assert np.array_equal(np.sort(ref[ok, 1]), np.sort(stored["radiosity"][:, 1]))
        v = accuracy.stored_vertices(sol.mesh, stored["points"], stored["faces"])
        assert np.all(np.linalg.norm(sol.mesh.vertex_sample[v] - stored["points"], axis=1) <= 1e-4)
        assert np.all(np.einsum("ij,ij->i", sol.mesh.vertex_normal[v], stored["normals"]) > 1 - 1e-9)
        same_face = sol.mesh.vertex_face[v] == stored["faces"]
        assert same_face.mean() > 0.98 and not sol.mesh.vertex_hidden[v[~same_face]].any()
