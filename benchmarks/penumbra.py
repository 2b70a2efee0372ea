"""Cost and accuracy of the penumbra modes (``penumbra``: off, exact, sampled at ``penumbra_tolerance``); prints JSON.

    .venv/bin/python benchmarks/penumbra.py [--shots 6] [--max-edge 0.34]

Accuracy: the partial-blocking scenes of thesis §3.3 (tests/test_methods.py:
``samples/emitter_blocker.usda`` with the receiver's ρ = 0.5, blocker centred and
shifted by 0.25 m) against the exact clipped answer of tests/exact_reference.py;
mean and max relative error over the receiving vertices.  Cost: the same and the
furniture room (``samples/furniture_room.usda``, its first ``--shots`` shots, the
eight lights), rays, occluders clipped and seconds against ``penumbra = "off"``
in the same run (the machine is shared: read the ratios).  Each configuration
runs ``--repeat`` times and keeps its fastest time.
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
from radiosity_usd.settings import Settings  # noqa: E402
from radiosity_usd.solve import solve
# the partial-blocking scenes and their exact answer, as the tests build them
from test_methods import PLACE_EDGE, place_blocker, place_errors  # noqa: E402

#: (label, settings): one ray per subsource, the exact clip, the sampled refinement at four tolerances
MODES = [("off", dict(penumbra="off")), ("exact", dict(penumbra="exact"))] + [
    (f"sampled {t:g}", dict(penumbra="sampled", penumbra_tolerance=t)) for t in (0.02, 0.01, 0.005, 0.002)]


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
    p.add_argument("--repeat", type=int, default=2)
    args = p.parse_args(argv)
    dirs = _Dirs(Path(tempfile.mkdtemp()))
    rows = []

    def timed(run):
        best = None
        for _ in range(max(1, args.repeat)):
            t = time.perf_counter()
            out = run()
            dt = time.perf_counter() - t
            best = dt if best is None else min(best, dt)
        return out, best

    def row(scene, label, kw, sol, dt, base, **extra):
        st = sol.stats
        r = dict(scene=scene, penumbra=label, settings=kw, vertices=sol.mesh.n_vertices, **extra,
                 rays=int(st["rays"]), rays_ratio=st["rays"] / base[0],
                 occluders_clipped=int(st["penumbra_clips"]), clip_fallbacks=int(st["penumbra_clip_fallbacks"]),
                 seconds=dt, time_ratio=dt / base[1], penumbra_vertex_shots=int(st["penumbra_vertex_shots"]))
        rows.append(r)
        print(json.dumps(r), flush=True)

    for shift in (0.0, 0.25):
        scene, blocker = place_blocker(dirs, shift)
        for _, kw in MODES:
            place_errors(scene, blocker, kw, PLACE_EDGE)  # compile
        base = None
        for label, kw in MODES:
            (sol, rel), dt = timed(lambda: place_errors(scene, blocker, kw, PLACE_EDGE))
            base = base or (sol.stats["rays"], dt)
            row(f"blocker shift {shift:g}", label, kw, sol, dt, base,
                mean_rel_error=float(rel.mean()), max_rel_error=float(rel.max()))
    room = read_stage(ROOT / "samples" / "furniture_room.usda")
    base = None
    for label, kw in MODES:
        sol, dt = timed(lambda: solve(room, Settings(max_edge=args.max_edge, max_shots=args.shots, **kw)))
        base = base or (sol.stats["rays"], dt)
        row(f"furniture room, {args.shots} shots", label, kw, sol, dt, base)
    return 0


if __name__ == "__main__":
    sys.exit(main())
