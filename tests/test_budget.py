"""The up-front bake estimate of radiosity_usd/budget.py against quantities counted on
real meshes and scenes (no timing: the seconds are a model, their error is measured by
benchmarks/scale.py and tabled in docs/scale.md)."""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np
import pytest

from radiosity_usd import budget, memory
from radiosity_usd.solve import hybrid as solver
from radiosity_usd.solve import solve
from radiosity_usd.io.usd_reader import read_stage
from radiosity_usd.kernels.shoot import select_subsources
from radiosity_usd.meshing import LUMINANCE, build_receiver_mesh
from radiosity_usd.accel import build_occluders
from radiosity_usd.settings import Settings

SAMPLES = Path(__file__).resolve().parents[1] / "samples"


@pytest.fixture(scope="module")
def thesis():
    return read_stage(str(SAMPLES / "thesis_room.usda"))


def test_estimated_vertices_match_the_mesh(thesis):
    # VERTICES_PER_ESTIMATED_ELEMENT turns the mesher's element bound into vertices
    for h in (0.5, 0.25):
        s = Settings(max_edge=h).resolved(thesis)
        est = budget.estimate_bake_time(thesis, s)
        mesh = build_receiver_mesh(thesis, h)
        assert est["vertices"] == pytest.approx(mesh.n_vertices, rel=0.3)
        assert est["elements"] >= mesh.n_elements  # an upper bound


def test_occluder_triangles_are_the_bsp_input(thesis):
    s = Settings(max_edge=0.5).resolved(thesis)
    est = budget.estimate_bake_time(thesis, s)
    assert est["occluder_triangles"] == build_occluders(thesis).v0.shape[0]


def test_subsource_formula_against_select_subsources(thesis):
    # per patch: max(triangles, area / (L^2 / 4), elongation) against the real cut of the
    # patch's bisection trees by the edge criterion alone (power criterion switched off)
    h = 0.25
    s = Settings(max_edge=h).resolved(thesis)
    mesh = build_receiver_mesh(thesis, h)
    L = s.max_subsource_edge
    node_u = np.ones((mesh.node_area.shape[0], 3))
    out = np.empty(mesh.node_area.shape[0], np.int32)
    predicted_k = budget.subsources_per_patch(thesis, L)
    ratios = []
    for p in range(mesh.patch_face.shape[0]):
        f = int(mesh.patch_face[p])
        k = select_subsources(mesh.patch_roots[p], mesh.node_area, mesh.node_edge, node_u,
                              mesh.node_child_start, mesh.node_child_count, mesh.node_children,
                              LUMINANCE.copy(), np.inf, L, out)
        ratios.append(k / predicted_k[f])
    ratios = np.array(ratios)
    assert np.all(ratios >= 0.25) and np.all(ratios <= 4.0)
    assert 0.5 <= np.exp(np.mean(np.log(ratios))) <= 2.0


def test_shots_grow_with_log_tolerance(thesis):
    a = budget.estimate_shots(thesis, Settings(max_edge=0.5, tolerance=1e-3).resolved(thesis))
    b = budget.estimate_shots(thesis, Settings(max_edge=0.5, tolerance=1e-4).resolved(thesis))
    assert 0 < a["rho"] < 1
    # each factor 10 in tolerance costs P_eff ln(10) / (1 - rho) shots
    assert b["shots"] - a["shots"] == pytest.approx(a["p_eff"] * math.log(10) / (1 - a["rho"]), abs=1.0)
    # the emitting patches are shot at least once each
    assert a["shots"] >= 4
    assert a["p_eff"] == pytest.approx(budget.TimeModel().patch_share * a["patches"])


def test_rho_is_the_area_weighted_reflectance(thesis):
    from radiosity_usd.meshing import face_areas

    est = budget.estimate_shots(thesis, Settings().resolved(thesis))
    area = face_areas(thesis)
    rho = thesis.face_reflectance @ LUMINANCE
    refl = ((thesis.face_emission @ LUMINANCE) == 0) & (rho > 0)
    assert est["rho"] == pytest.approx(float(np.sum(area[refl] * rho[refl]) / np.sum(area[refl])))


def test_time_terms_add_up_and_max_shots_caps(thesis, monkeypatch):
    s = Settings(max_edge=0.3).resolved(thesis)
    est = budget.estimate_bake(thesis, s)
    parts = est["read_s"] + est["mesh_s"] + est["bsp_s"] + est["shoot_s"] + est["write_s"]
    assert est["seconds"] == pytest.approx(parts)
    # every reflecting patch's first shot casts its rays, its second is recorded
    # (solver.ShotRows), the rest repeat the recording
    n_emit, k_emit, _, k_refl = budget.shot_subsources(thesis, s)
    m = budget.TimeModel()
    ray = m.ray_s * (est["occluder_triangles"] / 1000) ** m.ray_exponent
    loop = m.shot_element_s * est["elements"]
    shot = m.rays_per_pair * est["vertices"] * k_refl * ray
    first_shot = m.rays_per_pair * est["vertices"] * budget.typical_subsources(thesis, s) * ray * m.first_ray_share
    n_refl = est["shots"] - n_emit
    patches = budget.estimate_shots(thesis, s)["patches"]
    first = min(n_refl, patches)
    recorded = min(n_refl - first, int(m.reshoot_share * patches))
    assert 0 < recorded and first + recorded < n_refl
    lights = m.rays_per_pair * est["vertices"] * k_emit * ray
    assert est["shoot_s"] == pytest.approx(lights + (first + m.record_factor * recorded) * first_shot
                                           + (n_refl - first - recorded) * shot * m.row_pair_s / ray
                                           + est["shots"] * loop, rel=1e-3)  # vertices rounded
    # without recorded shots every reflector shot casts its rays
    monkeypatch.setattr(solver, "SHOT_ROWS_BYTES", 0)
    plain = budget.estimate_bake(thesis, s)
    assert plain["shoot_s"] == pytest.approx(lights + n_refl * shot + plain["shots"] * loop, rel=1e-3)
    monkeypatch.undo()
    assert est["bytes"] == budget.estimate_bake_memory(thesis, s)["bytes"]
    s.max_shots = 3
    assert budget.estimate_bake_time(thesis, s)["shots"] == 3


def test_finer_mesh_costs_more_per_shot(thesis):
    # vertices grow as 1 / h^2; subsources per shot too while the subsource edge is 4 h
    a = budget.estimate_bake_time(thesis, Settings(max_edge=0.4).resolved(thesis))
    b = budget.estimate_bake_time(thesis, Settings(max_edge=0.2).resolved(thesis))
    assert b["vertices"] / a["vertices"] == pytest.approx(4.0, rel=0.25)
    assert b["seconds_per_shot"] > 4.0 * a["seconds_per_shot"]
    assert b["shots"] == a["shots"]  # shots depend on patches, not on the mesh


def test_announce_only_long_bakes(thesis):
    s = Settings(max_edge=0.3).resolved(thesis)
    lines = []
    est = budget.announce_estimate(thesis, s, log=lines.append, min_seconds=0.0)
    assert len(lines) == 1 and f"{est['shots']:,} shots" in lines[0] and "GiB" in lines[0]
    budget.announce_estimate(thesis, s, log=lines.append, min_seconds=1e12)
    assert len(lines) == 1


def test_announce_logs_to_the_package_logger(thesis, caplog):
    s = Settings(max_edge=0.3).resolved(thesis)
    with caplog.at_level(logging.INFO, logger="radiosity_usd"):
        budget.announce_estimate(thesis, s, min_seconds=0.0)
    assert any(r.getMessage().startswith("estimate: about") for r in caplog.records)


def test_bake_hands_the_estimate_to_announce_and_records_it(tmp_path, monkeypatch):
    # api.bake calls the estimate after the memory check; the threshold is lowered so that
    # this small bake is announced, which tests the wiring, not the 10 s rule above
    import functools

    from radiosity_usd import api

    monkeypatch.setattr(api, "announce_estimate", functools.partial(budget.announce_estimate, min_seconds=0.0))
    lines = []
    root = Path(__file__).resolve().parents[1]
    result = api.bake(str(root / "samples" / "parallel_squares.usda"), str(tmp_path / "out.usda"),
                      overrides={"max_shots": 3}, announce=lines.append)
    assert len(lines) == 1 and lines[0].startswith("estimate: about ")
    assert 0 < result.stats["shots_estimate"] <= 3 and result.stats["time_estimate_s"] > 0
    # not for the methods the time model does not cover
    lines.clear()
    result = api.bake(str(root / "samples" / "parallel_squares.usda"), str(tmp_path / "out2.usda"),
                      overrides={"max_shots": 3, "method": "wallace"}, announce=lines.append)
    assert lines == [] and "time_estimate_s" not in result.stats


def test_two_level_estimate_shoots_the_lights_fine_and_the_rest_coarse(thesis):
    two_s = Settings(max_edge=0.1).resolved(thesis)  # the default indirect edge, diagonal / 32 = 0.24 m
    one_s = Settings(max_edge=0.1, indirect_max_edge=0.1).resolved(thesis)
    two = budget.estimate_bake_time(thesis, two_s)
    one = budget.estimate_bake_time(thesis, one_s)
    coarse = budget.estimate_bake_time(thesis, Settings(max_edge=two_s.indirect_max_edge).resolved(thesis))
    assert "coarse_vertices" in two and "coarse_vertices" not in one
    assert two["vertices"] == one["vertices"] and two["shots"] == one["shots"]
    assert two["coarse_vertices"] == coarse["vertices"]
    assert two["mesh_s"] == pytest.approx(one["mesh_s"] + coarse["mesh_s"], rel=0.05)
    # the shots after the lights cost what the coarse mesh's do, the lights what the fine mesh's do
    assert coarse["shoot_s"] < two["shoot_s"] < one["shoot_s"] / 4
    assert two["direct_s"] < two["shoot_s"]


def test_memory_estimate_counts_the_recorded_shots_within_their_budget(thesis, monkeypatch):
    """bytes = the meshes' part + the recordings' part; the recordings' part grows with
    the vertices that receive the reflectors' shots, up to SHOT_ROWS_BYTES."""
    s = Settings(max_edge=0.3).resolved(thesis)
    est = budget.estimate_bake_memory(thesis, s)
    assert est["bytes"] == est["mesh_bytes"] + est["rows_bytes"]
    vertices = budget.VERTICES_PER_ESTIMATED_ELEMENT * est["elements"]  # one level: every vertex receives
    assert est["rows_bytes"] == pytest.approx(min(solver.SHOT_ROWS_BYTES, budget.ROW_BYTES_PER_RECEIVER * vertices),
                                              rel=1e-6)
    assert est["mesh_bytes"] == pytest.approx(budget.FIXED_BYTES + budget.BYTES_PER_ESTIMATED_ELEMENT
                                              * est["elements"], rel=1e-6)
    monkeypatch.setattr(solver, "SHOT_ROWS_BYTES", 1000)
    assert budget.estimate_bake_memory(thesis, s)["rows_bytes"] == 1000


def test_short_memory_shrinks_the_recordings_and_never_stops_a_bake_for_them(thesis, monkeypatch):
    s = Settings(max_edge=0.3).resolved(thesis)
    est = budget.estimate_bake_memory(thesis, s)
    assert est["rows_bytes"] > 0
    # usable memory a little above the meshes' part, far below meshes + recordings
    limit = int(1.02 * est["mesh_bytes"] / budget.USABLE_SHARE)
    monkeypatch.setattr(budget, "available_memory", lambda: limit)
    checked = budget.check_memory(thesis, s)  # does not raise
    assert checked["rows_bytes"] == min(est["rows_bytes"], memory.shot_rows_budget(solver.SHOT_ROWS_BYTES, limit - est["mesh_bytes"]))
    assert checked["rows_bytes"] < est["rows_bytes"]
    assert memory.shot_rows_budget(solver.SHOT_ROWS_BYTES, limit) == int(min(solver.SHOT_ROWS_BYTES, 0.5 * budget.USABLE_SHARE * limit))
    assert memory.shot_rows_budget(solver.SHOT_ROWS_BYTES, 10**15) == solver.SHOT_ROWS_BYTES
    # the solver's recordings keep within the budget it finds
    monkeypatch.setattr(memory, "available_memory", lambda: 3_000_000)
    sol = solve(thesis, Settings(max_edge=0.5, max_shots=60))
    assert 0 < sol.stats["recorded_shots"]
    assert sol.stats["shot_rows_peak_bytes"] <= memory.shot_rows_budget(solver.SHOT_ROWS_BYTES) == 1_200_000


def test_a_scene_that_emits_nothing_is_estimated_without_a_tree_or_shots(thesis):
    """Nothing emits: the bake builds an empty occluder tree (accel.build_occluders) and
    shoots nothing, so the estimate has no BSP or shooting term; the same room with its
    light has both (the corpus chess set, which has no light, was estimated at 2 min for
    a 25 s bake, and now at 27 s)."""
    from dataclasses import replace

    dark = replace(thesis, face_emission=np.zeros_like(thesis.face_emission))
    st = Settings().resolved(thesis)
    lit_est, dark_est = budget.estimate_bake_time(thesis, st), budget.estimate_bake_time(dark, st)
    assert build_occluders(dark).v0.shape[0] == 0
    assert dark_est["bsp_s"] == 0.0 and dark_est["shoot_s"] == 0.0
    assert lit_est["bsp_s"] > 0.0 and lit_est["shoot_s"] > 0.0
    assert dark_est["mesh_s"] == lit_est["mesh_s"]
