"""Real USD files written by others (../shared/usd-corpus): each one bakes into a
valid layer, or stops with a one-line error naming the prim and the reason.

EXPECTED lists which does what; a change in behaviour fails the test.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

from radiosity_usd.cli import main
from radiosity_usd.io.usd_writer import validate_output

CORPUS = (Path(__file__).resolve().parents[2] / "shared" / "usd-corpus").resolve()

# entry file -> "bake" or the start of the error it must give (reflectance 1.0 is refused by design)
EXPECTED = {
    "usdwg/test_assets/schemaTests/usdGeom/meshes/mixed_faceVertexCounts/mixed.usda": "bake",
    "usdwg/test_assets/foundation/stage_configuration/metersPerUnit/metersPerUnit_mix.usda": "no visible UsdGeom.Mesh",
    "usdwg/test_assets/foundation/stage_configuration/upAxis/upAxis_Z.usda": "no visible UsdGeom.Mesh",
    "openusd/pxr/usdImaging/usdImagingGL/testenv/testUsdImagingGLMaterialXBasic/mxLights.usda": "no visible UsdGeom.Mesh",
    "usdwg/full_assets/StandardShaderBall/standard_shader_ball_scene.usda": "reflectance",
    "openusd/pxr/usdImaging/usdImagingGL/testenv/testUsdImagingGLGeomSubsets/testUsdImagingGLGeomSubsets.usda": "reflectance",
    "openusd/pxr/usdImaging/usdImagingGL/testenv/testUsdImagingGLBasicDrawing/basicDrawing/leftHanded.usda": "reflectance",
    "openusd/pxr/usdImaging/usdImagingGL/testenv/testUsdImagingGLVelocityMotion/scene.usda": "reflectance",
    "openusd/pxr/usdImaging/usdImagingGL/testenv/testUsdImagingGLPointInstancer/pi_pi_xform.usda": "reflectance",
    "openusd/pxr/usdImaging/usdImagingGL/testenv/testUsdImagingGLPreviewSurface/testPreviewSurfaceAnimated.usda": "reflectance",
}
SLOW = {"usdwg/full_assets/OpenChessSet/chess_set.usda"}


def entries():
    f = CORPUS / "_tools" / "entries.txt"
    if not f.exists():
        return []
    return [ln.strip() for ln in f.read_text().splitlines() if ln.strip() and not ln.startswith("#")]


def _params():
    out = []
    for e in entries():
        marks = [pytest.mark.slow] if e in SLOW or "OpenChessSet" in e else []
        out.append(pytest.param(e, marks=marks, id=e.split("/")[-1]))
    return out


@pytest.mark.skipif(not CORPUS.exists(), reason="usd-corpus not present")
@pytest.mark.parametrize("entry", _params())
def test_corpus_file_bakes_or_fails_with_one_clear_line(entry, tmp_path, capsys):
    src = CORPUS / entry
    before = hashlib.sha256(src.read_bytes()).hexdigest()
    out = tmp_path / "baked.usda"
    rc = main(["bake", str(src), "-o", str(out), "--tolerance", "1e-2", "--max-shots", "40", "-q"])
    err = capsys.readouterr().err.strip().splitlines()
    assert hashlib.sha256(src.read_bytes()).hexdigest() == before
    expected = EXPECTED.get(entry, "bake")
    if expected == "bake":
        assert rc == 0, err
        assert validate_output(str(out), baseline=str(src)) == []
    else:
        assert rc == 1
        assert not out.exists()
        assert len(err) == 1 and expected in err[0], err
        if expected == "reflectance":
            assert "/" in err[0].split("error:", 1)[1]  # names the prim


@pytest.mark.skipif(not CORPUS.exists(), reason="usd-corpus not present")
@pytest.mark.parametrize(
    "entry", [pytest.param(e, id=e.split("/")[-1]) for e, v in EXPECTED.items() if v == "reflectance"]
)
def test_refused_reflectance_bakes_when_clamping_is_asked_for(entry, tmp_path):
    src = CORPUS / entry
    out = tmp_path / "baked.usda"
    rc = main(["bake", str(src), "-o", str(out), "--clamp-reflectance", "--tolerance", "1e-2", "--max-shots", "40", "-q"])
    assert rc == 0
    assert validate_output(str(out), baseline=str(src)) == []
