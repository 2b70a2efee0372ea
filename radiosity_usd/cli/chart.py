"""``radiosity-usd chart``: run ``benchmarks/speed_accuracy.py`` (speed against accuracy of the
whole-solver methods) and write its JSON and chart (PNG + SVG).

    radiosity-usd chart [--quick] [--scenes furnace squares blocker cornell] [-o docs/images/speed_accuracy]
                        [--json PATH] [--metric mean_relative_error|max_relative_error|mean_delta_e2000]

The benchmark and its independent references live in the source checkout
(``benchmarks/``, ``tests/exact_reference.py``), not in the installed package;
the chart itself is :mod:`radiosity_usd.chart` (needs the ``chart`` extra, matplotlib).
"""

from __future__ import annotations

import argparse
import importlib.util
from pathlib import Path

from ..errors import RadiosityError

#: the benchmark script, relative to the package's parent directory (a source checkout)
SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "speed_accuracy.py"


def add_parser(subparsers) -> argparse.ArgumentParser:
    c = subparsers.add_parser("chart", help="speed-versus-accuracy benchmark of the methods and its chart")
    c.add_argument("--scenes", nargs="+", choices=("furnace", "squares", "blocker", "cornell"),
                   help="scenes to run (default: all four)")
    c.add_argument("--quick", action="store_true", help="a small sweep (about a minute)")
    c.add_argument("--tolerance", type=float, help="unshot-power tolerance of every run (default 1e-3)")
    c.add_argument("-o", "--output", help="chart path without suffix (default docs/images/speed_accuracy)")
    c.add_argument("--json", help="results JSON (default: OUTPUT.json)")
    c.add_argument("--metric", choices=("mean_relative_error", "max_relative_error", "mean_delta_e2000"),
                   help="error axis of the chart (default mean_relative_error)")
    c.add_argument("-q", "--quiet", action="store_true", help="no per-point progress lines")
    c.set_defaults(func=run)
    return c


def _load(script: Path):
    if not script.is_file():
        raise RadiosityError(f"{script}: not found; radiosity-usd chart runs the benchmark of a source checkout")
    spec = importlib.util.spec_from_file_location("radiosity_usd_speed_accuracy", script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def run(args: argparse.Namespace) -> int:
    argv = []
    if args.scenes:
        argv += ["--scenes", *args.scenes]
    if args.quick:
        argv.append("--quick")
    for flag in ("tolerance", "output", "json", "metric"):
        value = getattr(args, flag)
        if value is not None:
            argv += [f"--{flag}", str(value)]
    if args.quiet:
        argv.append("-q")
    return int(_load(SCRIPT).main(argv))
