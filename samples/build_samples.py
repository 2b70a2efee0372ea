"""Regenerate every USD file in samples/ from the builders in radiosity_usd.scenes.samples.

    python samples/build_samples.py                      # rewrite the .usda files
    python samples/build_samples.py --corpus-json PATH   # also refresh cornell_box_data.json

The files are deterministic: running this twice gives identical bytes, and
tests/test_samples.py checks that the committed files match the builders.
``cornell_box_data.json`` is a provenance copy of the corpus transcription of the
Cornell PCG "Cornell Box Data"; it is only replaced when --corpus-json is given.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import shutil
import sys

from radiosity_usd.scenes import samples, shadow_scenes

HERE = pathlib.Path(__file__).resolve().parent

#: file name -> (builder, keyword arguments); the single source of what samples/ holds
SAMPLES = {
    "cornell_box.usda": (samples.cornell_box, {"light": "emissive_mesh"}),
    "furnace_box.usda": (samples.furnace_box, {}),
    "parallel_squares.usda": (samples.parallel_squares, {}),
    # a 24 x 24 receiver grid (0.125 steps) has vertices on the edges of the
    # blocker's umbra and of the emitter, so per-vertex results show the shadow
    "emitter_blocker.usda": (samples.emitter_with_blocker, {"receiver_divisions": 24}),
    "box_under_light.usda": (shadow_scenes.box_under_light, {}),
    "chair_under_light.usda": (shadow_scenes.chair_under_light, {}),
    "sharp_penumbra.usda": (shadow_scenes.sharp_penumbra, {}),
}


def build(out_dir: pathlib.Path = HERE) -> list[pathlib.Path]:
    """Write every sample into out_dir; return the paths written."""
    return [builder(out_dir / name, **kwargs) for name, (builder, kwargs) in SAMPLES.items()]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=pathlib.Path, default=HERE, help="output folder (default: samples/)")
    parser.add_argument("--corpus-json", type=pathlib.Path,
                        help="cornell_box_data.json to copy into the output folder")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.corpus_json is not None:
        json.loads(args.corpus_json.read_text())      # refuse to copy something that is not JSON
        shutil.copyfile(args.corpus_json, args.out / "cornell_box_data.json")
    for path in build(args.out):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
