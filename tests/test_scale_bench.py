"""benchmarks/scale.py runs a small room to the end in its child process and reports the
shots' rays and subsources (the wrapper of the shoot kernel reads its arguments by name)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_a_small_scale_room_bakes_to_the_end():
    out = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "scale.py"), "--vertices", "3000", "--cells", "2x2",
                          "--lights", "2"], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    row = json.loads(out.stdout)["rows"][0]
    assert row["finished"] and row.get("error") is None, row.get("error")
    assert row["shots"] > 0 and row["rays"] > 0 and row["subsources"] >= row["shots"]
