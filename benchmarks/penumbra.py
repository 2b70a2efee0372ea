"""Cost and accuracy of the penumbra refinement (``penumbra_tolerance``); prints JSON.

    .venv/bin/python benchmarks/penumbra.py [--shots 6] [--max-edge 0.34]

Accuracy: the partial-blocking scenes of thesis §3.3 (tests/test_methods.py:
``samples/emitter_blocker.usda`` with the receiver's ρ = 0.5, blocker centred and
shifted by 0.25 m) against the exact clipped answer of tests/exact_reference.py;
mean and max relative error over the receiving vertices.  Cost: the same and the
furniture room (``samples/furniture_room.usda``, its first ``--shots`` shots, the
eight lights), rays and seconds against ``penumbra_tolerance = 0`` in the same
run (the machine is shared: read the ratios, the rays above all).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from radiosity_usd.io.usd_reader import read_stage  # noqa: E402
from radiosity_usd.solver import Settings, solve  # noqa: E402
# the partial-blocking scenes and their exact answer, as the tests build them
from test_methods import PLACE_EDGE, place_blocker, place_errors  # noqa: E402

TOLERANCES = (0.0, 0.02, 0.01, 0.005, 0.002)


class _Dirs:
    """What place_blocker needs of pytest's tmp_path_factory."""

    def __init__(self, root: Path):
        self.root = root

    def mktemp(self, name: str) -> Path:
        import tempfile

        return Path(tempfile.mkdtemp(prefix=name, dir=self.root))


def main(argv=None) -> int:
    import tempfile

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--shots", type=int, default=6)
    p.add_argument("--max-edge", type=float, default=0.34)
    args = p.parse_args(argv)
    dirs = _Dirs(Path(tempfile.mkdtemp()))
    rows = []
    for shift in (0.0, 0.25):
        scene, blocker = place_blocker(dirs, shift)
        place_errors(scene, blocker, dict(penumbra_tolerance=0.02), PLACE_EDGE)  # compile
        base = None
        for tol in TOLERANCES:
            t = time.perf_counter()
            sol, rel = place_errors(scene, blocker, dict(penumbra_tolerance=tol), PLACE_EDGE)
            dt = time.perf_counter() - t
            base = base or (sol.stats["rays"], dt)
            rows.append(dict(scene=f"blocker shift {shift:g}", penumbra_tolerance=tol, vertices=sol.mesh.n_vertices,
                             mean_rel_error=float(rel.mean()), max_rel_error=float(rel.max()),
                             rays=int(sol.stats["rays"]), rays_ratio=sol.stats["rays"] / base[0], seconds=dt,
                             time_ratio=dt / base[1], penumbra_vertex_shots=int(sol.stats["penumbra_vertex_shots"])))
            print(json.dumps(rows[-1]), flush=True)
    room = read_stage(ROOT / "samples" / "furniture_room.usda")
    base = None
    for tol in TOLERANCES:
        t = time.perf_counter()
        sol = solve(room, Settings(max_edge=args.max_edge, max_shots=args.shots, penumbra_tolerance=tol))
        dt = time.perf_counter() - t
        base = base or (sol.stats["rays"], dt)
        rows.append(dict(scene=f"furniture room, {args.shots} shots", penumbra_tolerance=tol,
                         vertices=sol.mesh.n_vertices, rays=int(sol.stats["rays"]),
                         rays_ratio=sol.stats["rays"] / base[0], seconds=dt, time_ratio=dt / base[1],
                         penumbra_vertex_shots=int(sol.stats["penumbra_vertex_shots"])))
        print(json.dumps(rows[-1]), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
