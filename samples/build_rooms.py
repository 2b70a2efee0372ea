"""Regenerate the benchmark rooms of issue 3 from radiosity_usd.scenes.rooms.

    python samples/build_rooms.py            # writes samples/thesis_room.usda, samples/furniture_room.usda

thesis_room.usda: the room of thesis §4.4 (97 polygons, four ceiling lights);
bake with ``--max-edge 0.34`` for about 4400 vertices.
furniture_room.usda: 16 x 12 x 3.5 m, 48 pieces of furniture, eight lights;
bake with ``--max-edge 0.17`` for about 100k vertices.
The files are deterministic functions of the builders' arguments.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

from radiosity_usd.scenes import rooms

HERE = pathlib.Path(__file__).resolve().parent

#: file name -> (builder, keyword arguments)
ROOMS = {
    "thesis_room.usda": (rooms.thesis_room, {}),
    "furniture_room.usda": (rooms.furniture_room, {}),
}


def build(out_dir: pathlib.Path = HERE) -> list[pathlib.Path]:
    return [builder(out_dir / name, **kwargs) for name, (builder, kwargs) in ROOMS.items()]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=pathlib.Path, default=HERE, help="output folder (default: samples/)")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for path in build(args.out):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
