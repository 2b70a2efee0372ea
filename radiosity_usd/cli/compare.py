"""``radiosity-usd compare A B``: per-vertex statistics between two bakes of the same scene
(or a bake and per-point reference values in JSON/NPZ), and an error heat map."""

from __future__ import annotations

import json


def add_parser(subparsers):
    c = subparsers.add_parser("compare", help="per-vertex error statistics between two bakes (B is the reference)")
    c.add_argument("a", help="baked USD file")
    c.add_argument("b", help="reference: a baked USD file, or per-point values (.json / .npz by prim path)")
    c.add_argument("--image", help="write an error heat map of A's geometry (.png with colour scale and legend, or .exr)")
    c.add_argument("--camera", default=None, help="camera prim for the heat map (default: the first camera, else auto)")
    c.add_argument("--width", type=int, default=480, help="heat-map width in pixels (default 480)")
    c.add_argument("--max-error", type=float, default=None, help="relative error shown as white (default: the 99th percentile)")
    return c


def run(args) -> int:
    from ..compare import compare, write_error_map

    c = compare(args.a, args.b)
    print(json.dumps(c.summary()))
    if args.image:
        write_error_map(args.a, c, args.image, camera=args.camera, width=args.width, hi=args.max_error)
    return 0
