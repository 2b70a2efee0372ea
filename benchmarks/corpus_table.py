"""Bake every entry file of ../shared/usd-corpus and print what happened, as JSON
and as the Markdown table of docs/corpus.md.

    python benchmarks/corpus_table.py [--markdown docs/corpus.md] [--skip-large]

Each file is baked by the CLI with the settings tests/test_corpus.py uses
(``--tolerance 1e-2 --max-shots 40``), in a child process (a failure in one
cannot affect the next), into a temporary directory.  For each: the outcome
(baked, or the one-line error), wall time, vertices, shots, textures used,
and the warnings (how many, and the first).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CORPUS = (ROOT.parent / "shared" / "usd-corpus").resolve()
LARGE = ("OpenChessSet",)


def entries() -> list[str]:
    f = CORPUS / "_tools" / "entries.txt"
    return [ln.strip() for ln in f.read_text().splitlines() if ln.strip() and not ln.startswith("#")]


def bake_one(entry: str, tmp: Path) -> dict:
    out = tmp / (Path(entry).stem + "_baked.usda")
    cmd = [sys.executable, "-m", "radiosity_usd.cli", "bake", str(CORPUS / entry), "-o", str(out),
           "--tolerance", "1e-2", "--max-shots", "40", "--json"]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    row = {"entry": entry, "exit_code": proc.returncode, "wall_s": round(wall, 2)}
    if proc.returncode == 0:
        summary = json.loads(proc.stdout.strip().splitlines()[-1])
        row.update(outcome="baked", vertices=summary.get("vertices"), shots=summary.get("shots"),
                   meshes=summary.get("meshes"), warnings=len(summary.get("warnings", [])),
                   first_warning=(summary.get("warnings") or [""])[0])
        from pxr import Usd, UsdGeom

        stage = Usd.Stage.Open(str(out))
        st = 0
        for prim in stage.Traverse(Usd.TraverseInstanceProxies()):
            if prim.IsA(UsdGeom.Mesh) and UsdGeom.PrimvarsAPI(prim).GetPrimvar("st"):
                st += 1
        row["meshes_with_st_carried"] = st
    else:
        lines = [ln for ln in proc.stderr.strip().splitlines() if ln.startswith("radiosity-usd: error")]
        row.update(outcome="error", error=(lines or proc.stderr.strip().splitlines() or [""])[-1])
    return row


def markdown(rows: list[dict]) -> str:
    out = ["| entry file | outcome | vertices | shots | wall (s) | warnings | why / first warning |",
           "|---|---|---|---|---|---|---|"]
    for r in rows:
        name = r["entry"].split("/")[-1]
        if r["outcome"] == "baked":
            why = r["first_warning"].replace(str(CORPUS) + "/", "").replace("|", "\\|")
            out.append(f"| `{name}` | baked | {r['vertices']} | {r['shots']} | {r['wall_s']} | {r['warnings']} | {why} |")
        else:
            why = r["error"].replace("radiosity-usd: error: ", "").replace(str(CORPUS) + "/", "").replace("|", "\\|")
            out.append(f"| `{name}` | error | | | {r['wall_s']} | | {why} |")
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--markdown", help="also write the table to this file (between the markers if present)")
    ap.add_argument("--skip-large", action="store_true", help="skip the chess set (minutes)")
    args = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for e in entries():
            if args.skip_large and any(k in e for k in LARGE):
                continue
            rows.append(bake_one(e, Path(d)))
            print(json.dumps(rows[-1]), flush=True)
    table = markdown(rows)
    if args.markdown:
        path = Path(args.markdown)
        text = path.read_text() if path.exists() else ""
        start, end = "<!-- corpus-table -->", "<!-- /corpus-table -->"
        if start in text and end in text:
            text = text[: text.index(start) + len(start)] + "\n" + table + text[text.index(end):]
        else:
            text = text + f"\n{start}\n{table}{end}\n"
        path.write_text(text)
    else:
        print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
