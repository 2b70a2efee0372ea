"""``radiosity-usd``: command-line front end (argument parsing, progress, exit codes; no logic).

    radiosity-usd bake INPUT -o OUTPUT [--flatten] [--max-edge M] [--tolerance T] ...

Exit codes: 0 success, 1 a RadiosityError (one-line message on stderr),
2 bad command line (argparse), 130 interrupted (Ctrl-C), 143 terminated (SIGTERM).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys

from .. import interrupts
from ..version import __version__
from ..errors import RadiosityError


def _load_heavy_modules() -> None:
    """Import pxr (every module the package uses) and the numba-compiled core, inside
    :func:`radiosity_usd.interrupts.held` (a signal during an import is raised after it)."""
    import importlib

    for name in ("Gf", "Kind", "Plug", "Sdf", "Tf", "Usd", "UsdGeom", "UsdLux", "UsdShade", "UsdValidation", "Vt"):
        importlib.import_module(f"pxr.{name}")
    from .. import api  # noqa: F401


def _subcommands() -> dict:
    """The subcommand modules (parser plus ``run``), imported when first needed so
    that importing this module stays light (see :mod:`radiosity_usd.interrupts`)."""
    from . import batch, chart, check, compare, diagnose, render

    return {"check": check, "render": render, "compare": compare, "diagnose": diagnose,
            "chart": chart, "batch": batch}


def _positive(text: str) -> float:
    v = float(text)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return v


def _fraction(text: str) -> float:
    v = float(text)
    if not 0 < v <= 1:
        raise argparse.ArgumentTypeError(f"must lie in (0, 1], got {text}")
    return v


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="radiosity-usd", description="Bake diffuse radiosity into USD.")
    p.add_argument("--version", action="version", version=f"radiosity-usd {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    b = sub.add_parser("bake", help="bake a USD stage into an output layer that composes over it")
    b.add_argument("input", help="input USD file (never modified)")
    b.add_argument("-o", "--output", required=True, help="output layer (.usda/.usdc/.usd)")
    b.add_argument("--flatten", action="store_true", default=None, help="write one standalone flattened stage")
    # setting flags default to None: a RadiositySettings prim on the stage sets what is
    # not given here; the defaults named in the help apply when neither says
    b.add_argument("--method", choices=("hybrid", "hemicube", "wallace"),
                   help="whole-solver method: the thesis' hybrid (analytic form factors, BSP rays), Cohen & "
                        "Greenberg's hemicube, or Wallace's ray-traced disks (default hybrid)")
    b.add_argument("--subdivision", choices=("uniform", "adaptive"),
                   help="receiver mesh: uniform (every edge <= max edge) or adaptive (max edge is the coarse "
                        "start, refined along shadow boundaries and radiosity gradients; default uniform)")
    b.add_argument("--max-edge", type=_positive, help="longest element edge in metres (default: scene diagonal / 32)")
    b.add_argument("--tolerance", type=_positive, help="stop when unshot power < this fraction of emitted (default 1e-3)")
    b.add_argument("--max-shots", type=int, help="upper bound on shots (default 100000)")
    b.add_argument("--max-subsource-power", type=_positive, help="largest share of emitted power per subsource (default 0.05)")
    b.add_argument("--max-subsource-edge", type=_positive, help="longest subsource edge in metres (default 4 x max edge)")
    b.add_argument("--indirect-max-edge", type=_positive,
                   help="receive bounced light on a mesh of this max edge in metres when it is at least 2 x max edge "
                        "(default: scene diagonal / 32; radiosity_usd/solve/twolevel.py)")
    b.add_argument("--penumbra", choices=("exact", "sampled", "off"),
                   help="receivers in a light's penumbra: the exact visible part of each subsource (default), "
                        "sampled and cut to --penumbra-tolerance, or off (one ray per subsource)")
    b.add_argument("--penumbra-tolerance", type=float,
                   help="the error a penumbra receiver may keep per shot, as a share of what it receives "
                        "(default 0.005)")
    b.add_argument("--near-distance", type=_positive, help="normalised distance below which subsources are split per receiver (default 1.0)")
    b.add_argument("--crease-angle", type=float, help="degrees; vertices split where faces meet more sharply (default 20)")
    b.add_argument("--area-threshold", type=_positive, help="smallest element area in m^2 (default: no bound)")
    b.add_argument("--form-factor-threshold", type=_fraction, metavar="F",
                   help="with --subdivision adaptive: split receiving elements while their form factor from the "
                        "shooting patch exceeds F, in (0, 1] (thesis 6.4; default: off)")
    b.add_argument("--visibility", choices=("rays", "hemicube+rays", "auto"),
                   help="visibility test: a BSP ray per pair, the hemicube pre-test with rays where it is "
                        "ambiguous, or per shot whichever is predicted cheaper (default rays)")
    b.add_argument("--hemicube-resolution", type=int,
                   help="pixels along a hemicube face's edge, even, >= 8 (default 128)")
    b.add_argument("--time", type=float, default=None, help="time code to read the stage at (default: the default time)")
    b.add_argument("--frames", metavar="A:B[:STEP]", default=None,
                   help="bake every time code from A to B (inclusive, STEP default 1) into time samples of one output")
    b.add_argument("--clamp-reflectance", action="store_true", help="clamp reflectance >= 1 to 0.999 instead of failing")
    b.add_argument("--snapshots", metavar="DIR", help="write a preview image of the bake every --every shots into DIR")
    b.add_argument("--every", type=int, default=10, help="shots between snapshots (default 10)")
    b.add_argument("--snapshot-layers", action="store_true", help="keep the intermediate USD layer beside each snapshot image")
    b.add_argument("--json", action="store_true", help="print the summary as JSON")
    b.add_argument("-q", "--quiet", action="store_true", help="print nothing but errors")
    b.add_argument("-v", "--verbose", action="store_true", help="print warnings and per-shot progress")
    for module in _subcommands().values():
        module.add_parser(sub)
    return p


def _cmd_bake(args) -> int:
    from ..api import bake

    overrides = {
        key: getattr(args, key)
        for key in ("method", "max_edge", "tolerance", "max_shots", "max_subsource_power", "max_subsource_edge",
                    "indirect_max_edge",
                    "near_distance", "crease_angle", "area_threshold", "form_factor_threshold", "visibility",
                    "hemicube_resolution",
                    "subdivision", "penumbra", "penumbra_tolerance")
    }
    from .progress import bake_progress, closing_after

    # a bar on a terminal, per-shot lines with --verbose, nothing otherwise (radiosity_usd/cli/progress.py)
    progress = bake_progress(args.input, overrides, verbose=args.verbose, quiet=args.quiet or args.json)
    bake = closing_after(bake, progress)

    result = bake(
        args.input,
        args.output,
        overrides=overrides,
        time_code=args.time,
        frames=args.frames,
        flatten=args.flatten,
        clamp_reflectance=args.clamp_reflectance,
        progress=progress,
        snapshots=args.snapshots,
        snapshot_every=args.every,
        snapshot_layers=args.snapshot_layers,
        announce=None if (args.quiet or args.json) else (lambda line: print(f"radiosity-usd: {line}", file=sys.stderr)),
    )
    s = result.stats
    if args.json:
        print(json.dumps({"output": result.output_path, "warnings": result.scene.warnings, **s}, default=float))
    elif not args.quiet:
        for w in result.scene.warnings:
            print(f"warning: {w}", file=sys.stderr)
        conv = "converged" if s.get("converged", True) else "NOT converged (max shots reached)"
        print(
            f"baked {s['meshes']} meshes -> {result.output_path}\n"
            f"  {s['vertices']} vertices, {s['elements']} elements, {s['shots']} shots, {s['rays']} rays\n"
            f"  residual {s['residual']:.2e} of emitted power ({conv})\n"
            f"  time: read {s['time_read_s']:.2f} s, mesh {s['time_mesh_s']:.2f} s, bsp {s['time_bsp_s']:.2f} s, "
            f"shoot {s['time_shoot_s']:.2f} s, write {s['time_write_s']:.2f} s, total {s['time_total_s']:.2f} s"
        )
    return 0


def main(argv=None) -> int:
    try:
        with interrupts.raising():
            with interrupts.held():
                parser = build_parser()
            args = parser.parse_args(argv)
            logging.basicConfig(level=logging.WARNING if getattr(args, "verbose", False) else logging.ERROR,
                                format="%(levelname)s: %(message)s")
            with interrupts.held():
                _load_heavy_modules()
            if args.command == "bake":
                return _cmd_bake(args)
            return _subcommands()[args.command].run(args)
    except RadiosityError as e:
        print(f"radiosity-usd: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as e:
        terminated = isinstance(e, interrupts.Terminated)
        print("radiosity-usd: interrupted" + (" (SIGTERM)" if terminated else ""), file=sys.stderr)
        return 143 if terminated else 130


