"""``radiosity-usd render BAKED -o IMAGE``: the render subcommand (parsing only)."""

from __future__ import annotations

import argparse


def add_parser(subparsers) -> argparse.ArgumentParser:
    r = subparsers.add_parser("render", help="render a baked stage to an image (EXR linear, PNG display)")
    r.add_argument("input", help="baked USD file")
    r.add_argument("-o", "--output", required=True, help="image file: .exr (linear radiance) or .png (sRGB)")
    r.add_argument("--camera", default=None, help="UsdGeom.Camera prim path, or 'auto' (default: the stage's first camera, else auto)")
    r.add_argument("--width", type=int, default=640, help="image width in pixels (default 640)")
    r.add_argument("--height", type=int, default=None, help="image height (default: from the camera aperture, or 3/4 of the width)")
    r.add_argument("--wireframe", action="store_true", help="overlay the mesh edges")
    r.add_argument("--exposure", type=float, default=None, help="PNG display scale factor (default: automatic)")
    r.add_argument("--time", type=float, default=None, help="time code (default: the default time)")
    return r


def run(args) -> int:
    from ..render import render

    res = render(args.input, args.output, camera=args.camera, width=args.width, height=args.height,
                 wireframe=args.wireframe, time=args.time, exposure=args.exposure)
    if not getattr(args, "quiet", False):
        print(f"rendered {res.triangles} triangles from camera {res.camera} -> {args.output} (exposure {res.exposure:.4g})")
    return 0
