"""``radiosity-usd diagnose cross-section``: error maps of the form-factor methods (thesis Fig. 3.13-3.17).

    radiosity-usd diagnose cross-section [--method M ...] [--aspect A ...] [--obstacle] [--shift S]
                                         [--resolution W] [--hemicube-resolution R] [--coverage area|centre]
                                         [--disks N] [--error-range E] -o OUTPUT_DIR

Writes, per aspect ratio and method, ``<tag>_<method>_energy.{exr,png}`` and
``<tag>_<method>_error.{exr,png}`` (relative error against exact ``analytic``)
and ``<tag>_summary.json``.  The lead wires :func:`add_parser` / :func:`run`
into ``radiosity_usd.cli``.
"""

from __future__ import annotations

import argparse
import sys

from ..errors import RadiosityError
from ..formfactors import DISKS, FORM_FACTOR_METHODS, HEMICUBE_RESOLUTION


def _positive(text: str) -> float:
    v = float(text)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return v


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``diagnose`` (with its ``cross-section`` subcommand) to an argparse subparsers object."""
    d = subparsers.add_parser("diagnose", help="diagnostic images of the form-factor methods")
    dsub = d.add_subparsers(dest="diagnose_command", required=True)
    c = dsub.add_parser("cross-section", help="energy and error maps over a cross-section above a unit source (Fig. 3.13-3.17)")
    c.add_argument("--method", nargs="+", default=sorted(FORM_FACTOR_METHODS), choices=sorted(FORM_FACTOR_METHODS),
                   help="methods to map (default: all)")
    c.add_argument("--aspect", nargs="+", type=_positive, default=[1.0], help="source aspect ratios 1:A (default 1)")
    c.add_argument("--obstacle", action="store_true", help="add the 0.5 x 0.5 obstacle at height 0.25 (§3.3)")
    c.add_argument("--shift", type=float, default=0.0, help="shift of the obstacle along x (Fig. 3.17: 0.25)")
    c.add_argument("--resolution", type=int, default=160, help="map width in pixels (default 160)")
    c.add_argument("--hemicube-resolution", type=int, default=HEMICUBE_RESOLUTION, help=f"hemicube top-face pixels (default {HEMICUBE_RESOLUTION})")
    c.add_argument("--coverage", choices=["area", "centre"], default="area", help="hemicube pixel coverage rule (default area)")
    c.add_argument("--disks", type=int, default=DISKS, help=f"disks per source for wallace / wong_disk (default {DISKS})")
    c.add_argument("--error-range", type=_positive, default=0.5, help="relative error shown as the full colour range (default 0.5)")
    c.add_argument("-o", "--output-dir", required=True, help="directory for the images (created if missing)")
    c.set_defaults(func=run)
    return d


def run(args: argparse.Namespace) -> int:
    """Make the maps; 0 on success, 1 on a RadiosityError or bad value (one line on stderr)."""
    from ..diagnose import cross_section_maps, write_cross_section

    try:
        if args.resolution < 2:
            raise ValueError(f"--resolution must be >= 2, got {args.resolution}")
        methods = list(dict.fromkeys(["analytic", *args.method]))
        for a in args.aspect:
            maps = cross_section_maps(methods, aspect=a, obstacle=args.obstacle, shift=args.shift,
                                      resolution=args.resolution, hemicube_resolution=args.hemicube_resolution,
                                      coverage=args.coverage, disks=args.disks)
            tag = f"aspect{a:g}" + (f"_obstacle_shift{args.shift:g}" if args.obstacle else "")
            for path in write_cross_section(args.output_dir, maps, tag, args.error_range):
                print(path)
    except (RadiosityError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


def main(argv=None) -> int:
    """Stand-alone entry (``python -m radiosity_usd.cli.diagnose cross-section ...``)."""
    p = argparse.ArgumentParser(prog="radiosity-usd")
    sub = p.add_subparsers(dest="command", required=True)
    add_parser(sub)
    args = p.parse_args(["diagnose", *(sys.argv[1:] if argv is None else argv)])
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
