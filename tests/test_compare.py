"""compare: zero against itself, the perturbation against a perturbed copy."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from radiosity_usd import Settings, bake
from radiosity_usd.compare import compare, delta_e2000, load_values, write_error_map

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    out = tmp_path_factory.mktemp("cmp") / "blocker.usda"
    bake(ROOT / "samples" / "emitter_blocker.usda", out, Settings(max_edge=0.3, tolerance=1e-4))
    return out


def test_compare_with_itself_is_zero(baked):
    c = compare(baked, baked)
    assert c.vertices > 50
    assert c.mean_relative_error == 0 and c.max_relative_error == 0
    assert c.mean_delta_e2000 == 0 and c.p95_delta_e2000 == 0


def test_compare_against_a_perturbed_copy_gives_the_perturbation(baked, tmp_path):
    ref = load_values(baked)
    rng = np.random.default_rng(7)
    factors = {k: 1.0 + rng.uniform(-0.1, 0.1, (v.shape[0], 1)) for k, v in ref.items()}
    perturbed = {k: v * factors[k] for k, v in ref.items()}
    f = tmp_path / "perturbed.json"
    f.write_text(json.dumps({k: v.tolist() for k, v in perturbed.items()}))
    c = compare(f, baked)
    # relative luminance error of a uniform scale per vertex is |factor - 1| where the reference is lit
    lum = np.concatenate([ref[k] @ [0.2126, 0.7152, 0.0722] for k in sorted(ref)])
    fac = np.concatenate([factors[k][:, 0] for k in sorted(ref)])
    lit = lum > 1e-3 * lum.mean()
    got = np.concatenate([c.per_vertex_relative[k] for k in sorted(ref)])
    np.testing.assert_allclose(got[lit], np.abs(fac[lit] - 1), rtol=1e-9)
    assert c.max_relative_error <= 0.1 + 1e-12
    assert c.mean_delta_e2000 > 0
    np.savez(tmp_path / "ref.npz", **{k: v for k, v in ref.items()})
    assert compare(tmp_path / "ref.npz", baked).max_relative_error == 0


def test_delta_e2000_is_zero_for_equal_and_grows_with_difference():
    a = np.array([[0.2, 0.3, 0.4], [0.5, 0.5, 0.5]])
    assert np.all(delta_e2000(a, a) == 0)
    d1 = delta_e2000(a, a * 1.05)
    d2 = delta_e2000(a, a * 1.2)
    assert np.all(d2 > d1) and np.all(d1 > 0)


def test_error_map_image(baked, tmp_path):
    c = compare(baked, baked)
    info = write_error_map(baked, c, tmp_path / "err.png", camera="auto", width=120)
    assert (tmp_path / "err.png").stat().st_size > 0 and info["lo"] == 0.0


def test_compare_command_line(baked, tmp_path, capsys):
    from radiosity_usd.cli import main

    assert main(["compare", str(baked), str(baked), "--image", str(tmp_path / "e.png"), "--width", "64"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["max_relative_error"] == 0 and out["vertices"] > 50
    assert (tmp_path / "e.png").exists()
    assert main(["compare", str(baked), str(tmp_path / "missing.json")]) == 1
