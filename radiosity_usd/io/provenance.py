"""Provenance: which files a bake was made from, and whether they have changed since.

``input_layers(path)`` lists every layer the composed input stage uses (root
layer, sublayers, references, payloads, clips that composed), each with its
resolved file path and the SHA-256 of that file's bytes (a layer inside a
``.usdz`` package is hashed as the package file).  ``source_files`` does the same
for the other files the reader read (textures, light textures).  Both lists and
the tool's version go into the baked layer's ``customLayerData``, and
``check_bake`` compares them with the files and the tool as they are now.
"""

from __future__ import annotations

import hashlib
import os

from pxr import Sdf, Usd

from ..errors import SceneError
from ..version import __version__


def file_sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _layer_file(layer: Sdf.Layer) -> str | None:
    if layer.anonymous:
        return None
    real = layer.realPath
    if not real:
        return None
    # a layer inside a package: "/path/pkg.usdz[inner.usdc]"
    if real.endswith("]") and "[" in real:
        real = real[: real.index("[")]
    return real if os.path.isfile(real) else None


def _package_file(path: str) -> str:
    """The file holding ``path``: a file inside a package ("/p/pkg.usdz[tex.png]") is the package."""
    return path[: path.index("[")] if path.endswith("]") and "[" in path else path


def source_files(paths) -> list[dict]:
    """``[{"path", "sha256"}, ...]`` of the files behind ``paths`` (resolved asset paths; a
    file inside a package stands for the package), those that exist, in the given order."""
    out = {}
    for p in paths:
        f = os.path.abspath(_package_file(os.fspath(p)))
        if f not in out and os.path.isfile(f):
            out[f] = {"path": f, "sha256": file_sha256(f)}
    return list(out.values())


def input_layers(path) -> list[dict]:
    """``[{"identifier", "path", "sha256"}, ...]`` of the files the composed stage uses, sorted by path."""
    path = os.fspath(path)
    try:
        stage = Usd.Stage.Open(path, Usd.Stage.LoadAll)
    except Exception as e:
        raise SceneError(f"cannot open {path}: {str(e).strip().splitlines()[-1] if str(e).strip() else e}") from None
    seen = {}
    for layer in stage.GetUsedLayers():
        f = _layer_file(layer)
        if f and f not in seen:
            seen[f] = {"identifier": layer.identifier, "path": os.path.abspath(f), "sha256": file_sha256(f)}
    return [seen[k] for k in sorted(seen)]


def read_bake_provenance(path) -> dict:
    """The ``radiosity_usd`` dictionary of a baked layer's customLayerData."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise SceneError(f"cannot open {path}: no such file")
    layer = Sdf.Layer.FindOrOpen(path)
    if layer is None:
        raise SceneError(f"cannot open {path}: not a USD layer")
    data = dict(layer.customLayerData).get("radiosity_usd")
    if not data:
        raise SceneError(f"{path}: not a radiosity_usd bake (no customLayerData['radiosity_usd'])")
    return data


def check_bake(path) -> list[str]:
    """Reasons the bake at ``path`` is stale against its inputs as they are now ([] = up to date)."""
    data = read_bake_provenance(path)
    inp = data.get("input", {})
    recorded = dict(zip(list(inp.get("layer_paths", [])), list(inp.get("layer_sha256", []))))
    if not recorded:
        return [f"{path}: records no input layers; cannot tell whether it is up to date"]
    reasons = []
    if data.get("version") != __version__:
        reasons.append(f"baked by radiosity_usd {data.get('version', '(unknown)')}, this is {__version__}")
    for p, sha in sorted(recorded.items()):
        if not os.path.isfile(p):
            reasons.append(f"input layer {p} no longer exists")
        elif file_sha256(p) != sha:
            reasons.append(f"input layer {p} has changed since the bake")
    files = dict(zip(list(inp.get("file_paths", [])), list(inp.get("file_sha256", []))))
    for p, sha in sorted(files.items()):
        if not os.path.isfile(p):
            reasons.append(f"input file {p} no longer exists")
        elif file_sha256(p) != sha:
            reasons.append(f"input file {p} has changed since the bake")
    root = data.get("input", {}).get("path")
    if root and os.path.isfile(root) and not reasons:
        now = {d["path"] for d in input_layers(root)}
        for p in sorted(now - set(recorded)):
            reasons.append(f"the input now also uses {p}")
        for p in sorted(set(recorded) - now):
            reasons.append(f"the input no longer uses {p}")
    return reasons
