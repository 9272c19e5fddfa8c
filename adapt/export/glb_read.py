"""Reading a GLB back: its JSON and binary chunk, any accessor as a numpy array, and a summary
of what it holds (what :func:`adapt.export.gltf.write_glb` reports and the tests compare).
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

from adapt.export.glb import COMPONENT_DTYPES, TYPE_WIDTHS
from headfit.errors import HeadfitError


def parse_glb(data: bytes, path=None):
    """``(gltf_json, bin_chunk)`` of GLB bytes; raises HeadfitError on a malformed file."""
    if len(data) < 20 or data[:4] != b"glTF":
        raise HeadfitError("not a GLB file (bad magic)", path=path)
    _, version, total = struct.unpack_from("<4sII", data, 0)
    if version != 2 or total > len(data):
        raise HeadfitError(f"unsupported or truncated GLB (version {version}, {len(data)}/{total} bytes)",
                           path=path)
    off, js, bin_ = 12, None, b""
    while off + 8 <= total:
        ln, kind = struct.unpack_from("<I4s", data, off)
        chunk = data[off + 8: off + 8 + ln]
        if kind == b"JSON":
            js = json.loads(chunk.decode("utf-8"))
        elif kind == b"BIN\0":
            bin_ = chunk
        off += 8 + ln
    if js is None:
        raise HeadfitError("GLB has no JSON chunk", path=path)
    return js, bin_


def read_glb(path):
    """``(gltf_json, bin_chunk)`` of a ``.glb`` file."""
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise HeadfitError(f"cannot read: {e.strerror}", path=path) from None
    return parse_glb(data, path)


def read_accessor(g, bin_, index) -> np.ndarray:
    """Decode accessor ``index`` (dense, sparse or implicit zeros) to a numpy array."""
    a = g["accessors"][index]
    dt, w, n = COMPONENT_DTYPES[a["componentType"]], TYPE_WIDTHS[a["type"]], a["count"]

    def from_view(bv_index, count, dtype, width, extra_offset=0):
        bv = g["bufferViews"][bv_index]
        start = bv.get("byteOffset", 0) + extra_offset
        return np.frombuffer(bin_, dtype=dtype, count=count * width, offset=start).reshape(count, width)

    out = (from_view(a["bufferView"], n, dt, w, a.get("byteOffset", 0)).copy()
           if "bufferView" in a else np.zeros((n, w), dt))
    sp = a.get("sparse")
    if sp:
        idx = from_view(sp["indices"]["bufferView"], sp["count"], COMPONENT_DTYPES[sp["indices"]["componentType"]],
                        1, sp["indices"].get("byteOffset", 0))[:, 0]
        out[idx] = from_view(sp["values"]["bufferView"], sp["count"], dt, w, sp["values"].get("byteOffset", 0))
    return out[:, 0] if w == 1 else out


def morph_targets(g, bin_) -> dict:
    """Every mesh's morph targets by name: ``{mesh name: {target name: (n, 3) float64}}``, in
    the file's units (metres for our files), the names from ``mesh.extras.targetNames``."""
    out = {}
    for m in g.get("meshes", []):
        names = (m.get("extras") or {}).get("targetNames", [])
        targets = m["primitives"][0].get("targets", [])
        if names and len(names) == len(targets):
            out[m["name"]] = {n: read_accessor(g, bin_, t["POSITION"]).astype(np.float64) for n, t in zip(names, targets)}
    return out


def summarize(g, bin_) -> dict:
    """What a glTF document holds: per mesh its counts, target names and kinds of data; the
    node, animation, skin and image lists; ``asset.extras``; the binary chunk's size."""
    meshes = {}
    for m in g.get("meshes", []):
        p = m["primitives"][0]
        meshes[m["name"]] = {
            "vertices": g["accessors"][p["attributes"]["POSITION"]]["count"],
            "triangles": g["accessors"][p["indices"]]["count"] // 3,
            "targets": len(p.get("targets", [])),
            "target_names": (m.get("extras") or {}).get("targetNames", []),
            "sparse_targets": sum("sparse" in g["accessors"][t["POSITION"]] or
                                  "bufferView" not in g["accessors"][t["POSITION"]]
                                  for t in p.get("targets", [])),
            "textured": "baseColorTexture" in g["materials"][p["material"]]["pbrMetallicRoughness"],
            "skinned": "JOINTS_0" in p["attributes"],
        }
    return {
        "meshes": meshes,
        "nodes": [n.get("name") for n in g.get("nodes", [])],
        "animations": [a["name"] for a in g.get("animations", [])],
        "skins": len(g.get("skins", [])),
        "images": len(g.get("images", [])),
        "asset_extras": g["asset"].get("extras", {}),
        "bytes_bin": len(bin_),
    }


def read_glb_summary(path) -> dict:
    """Summary of a ``.glb``: meshes (vertices, triangles, targets, names), nodes, animations."""
    return summarize(*read_glb(path))
