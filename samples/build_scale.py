"""Generate the synthetic scenes of the scale benchmark (issue 10, docs/scale.md).

    python samples/build_scale.py --out DIR [--cells 12x8] [--lights 8] [--vertices 10000,30000,...]

Writes ``DIR/scale_room.usda`` (radiosity_usd.scenes.rooms.scale_room: a 24 x 16 x 3.5 m
room, 96 pieces of furniture, 8 ceiling lights by default) and prints JSON with the
``--max-edge`` that meshes it to about each requested number of output vertices.

One room geometry serves every size: the input polygons and the lights stay
fixed and only the element size changes, so the growth measured against output
vertices is the solver's, not the scene's (a bigger room would also bring more
patches to shoot from).  Nothing here is committed to samples/: the benchmark
generates into a temporary directory (a 1M-vertex bake is hundreds of MB).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

DEFAULT_CELLS = (12, 8)
DEFAULT_LIGHTS = 8
DEFAULT_VERTICES = (10_000, 30_000, 100_000, 300_000, 1_000_000)
#: max edge of the calibration mesh (m): meshed for real to measure vertices per estimated element
CALIBRATION_EDGE = 0.5


def build(out_dir, *, cells=DEFAULT_CELLS, lights=DEFAULT_LIGHTS) -> pathlib.Path:
    from radiosity_usd.scenes.rooms import scale_room

    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    return scale_room(out_dir / "scale_room.usda", cells=tuple(cells), lights=int(lights))


def _estimated_elements(scene, h: float) -> int:
    from radiosity_usd.meshing import estimate_elements, face_max_edges

    return estimate_elements(scene, face_max_edges(scene, h))


def vertices_per_estimated_element(scene, h: float = CALIBRATION_EDGE) -> float:
    """Mesh once at ``h`` and return real vertices / the mesher's element estimate."""
    from radiosity_usd.meshing import build_receiver_mesh

    mesh = build_receiver_mesh(scene, h)
    return mesh.n_vertices / _estimated_elements(scene, h)


def max_edge_for(scene, target_vertices: int, ratio: float) -> float:
    """The max edge (m, 3 significant digits) whose element estimate times ``ratio`` is
    ``target_vertices`` (bisection on log h; the estimate is monotone in h)."""
    lo, hi = 1e-3, 10.0
    for _ in range(60):
        mid = (lo * hi) ** 0.5
        if _estimated_elements(scene, mid) * ratio > target_vertices:
            lo = mid
        else:
            hi = mid
    return float(f"{(lo * hi) ** 0.5:.3g}")


def plan(path, targets=DEFAULT_VERTICES) -> dict:
    """{"ratio": vertices per estimated element, "points": [{"target_vertices", "max_edge"}]}"""
    from radiosity_usd.io.usd_reader import read_stage

    scene = read_stage(str(path))
    ratio = vertices_per_estimated_element(scene)
    return {"scene": str(path), "input_polygons": int(scene.n_faces), "vertices_per_estimated_element": ratio,
            "points": [{"target_vertices": int(t), "max_edge": max_edge_for(scene, int(t), ratio)} for t in targets]}


def _cells(text: str) -> tuple[int, int]:
    a, b = text.lower().split("x")
    return int(a), int(b)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=pathlib.Path, required=True, help="output folder (not samples/)")
    ap.add_argument("--cells", type=_cells, default=DEFAULT_CELLS, help="furniture grid NXxNY (default 12x8)")
    ap.add_argument("--lights", type=int, default=DEFAULT_LIGHTS, help="emissive ceiling tiles (default 8)")
    ap.add_argument("--vertices", default=",".join(map(str, DEFAULT_VERTICES)),
                    help="comma-separated output vertex targets")
    args = ap.parse_args(argv)
    path = build(args.out, cells=args.cells, lights=args.lights)
    print(json.dumps(plan(path, [int(v) for v in args.vertices.split(",")]), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
