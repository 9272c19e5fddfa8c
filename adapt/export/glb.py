"""The GLB container: a glTF 2.0 JSON document and its one binary buffer, built up accessor by
accessor (:class:`GlbBuilder`), and the constants of the format.

glTF's lengths are metres (the head frame's millimetres times :data:`MM_TO_M`); accessor
component types and buffer-view targets are the WebGL numbers glTF uses.
"""

from __future__ import annotations

import io
import json
import struct

import numpy as np

from headfit.jsonio import json_default, jsonable

MM_TO_M = 0.001
FLOAT, UINT, USHORT, UBYTE = 5126, 5125, 5123, 5121
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
#: numpy type of each accessor component type.
COMPONENT_DTYPES = {FLOAT: np.float32, UINT: np.uint32, USHORT: np.uint16, UBYTE: np.uint8}
#: components per element of each accessor type.
TYPE_WIDTHS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


class GlbBuilder:
    """Accumulates the binary chunk and the JSON arrays of a glTF asset; :meth:`glb` joins them."""

    def __init__(self):
        self.bin = io.BytesIO()
        self.g = {"asset": {"version": "2.0", "generator": "headfit"}, "buffers": [],
                  "bufferViews": [], "accessors": []}
        self._textures: dict[bytes, int] = {}  # encoded image -> its texture (see texture())

    @classmethod
    def from_glb(cls, g: dict, bin_: bytes) -> "GlbBuilder":
        """A builder that goes on from a parsed GLB (:func:`adapt.export.glb_read.parse_glb`):
        new accessors are appended after its binary chunk (to add an animation to a file)."""
        b = cls()
        b.g = g
        for key in ("buffers", "bufferViews", "accessors"):
            g.setdefault(key, [])
        b.bin.write(bin_)
        return b

    def view(self, data: bytes, target=None) -> int:
        """Append ``data`` (4-byte aligned) as a buffer view; returns its index."""
        pad = (-self.bin.tell()) % 4
        self.bin.write(b"\0" * pad)
        bv = {"buffer": 0, "byteOffset": self.bin.tell(), "byteLength": len(data)}
        if target is not None:
            bv["target"] = target
        self.bin.write(data)
        self.g["bufferViews"].append(bv)
        return len(self.g["bufferViews"]) - 1

    def texture(self, data: bytes, name: str) -> int:
        """The index of a texture of the encoded image ``data`` (PNG or JPEG, told by its first
        bytes), bilinear with mipmaps, clamped; the same bytes again give the same texture (the
        eyeballs share their iris: one image in the file)."""
        if data in self._textures:
            return self._textures[data]
        g = self.g
        for key in ("samplers", "images", "textures"):
            g.setdefault(key, [])
        if not g["samplers"]:
            g["samplers"].append({"magFilter": 9729, "minFilter": 9987, "wrapS": 33071, "wrapT": 33071})
        mime = "image/jpeg" if data[:2] == b"\xff\xd8" else "image/png"
        g["images"].append({"bufferView": self.view(data), "mimeType": mime, "name": name})
        g["textures"].append({"sampler": 0, "source": len(g["images"]) - 1})
        self._textures[data] = len(g["textures"]) - 1
        return self._textures[data]

    def accessor(self, arr, ctype=FLOAT, atype=None, target=None, minmax=False, normalized=False) -> int:
        """Append ``arr`` as a dense accessor of component type ``ctype``; returns its index.

        ``minmax``: record the column bounds (glTF requires them on positions).
        """
        arr = np.ascontiguousarray(arr)
        dt = COMPONENT_DTYPES[ctype]
        arr = arr.astype(dt)
        width = 1 if arr.ndim == 1 else arr.shape[1]
        atype = atype or {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4", 16: "MAT4"}[width]
        acc = {"bufferView": self.view(arr.tobytes(), target), "componentType": ctype,
               "count": int(arr.shape[0]), "type": atype}
        if normalized:
            acc["normalized"] = True
        if minmax:
            a2 = arr.reshape(len(arr), -1)
            if len(a2) > 64:  # column by column: numpy reduces down a long (N, 3) element by element
                lo = np.array([a2[:, i].min() for i in range(a2.shape[1])], dt)
                hi = np.array([a2[:, i].max() for i in range(a2.shape[1])], dt)
            else:
                lo, hi = a2.min(0), a2.max(0)
            if dt is np.float32:  # tolist() of float32 gives _num's float(np.float32(x))
                acc["min"], acc["max"] = lo.tolist(), hi.tolist()
            else:
                acc["min"], acc["max"] = [_num(x) for x in lo], [_num(x) for x in hi]
        self.g["accessors"].append(acc)
        return len(self.g["accessors"]) - 1

    def morph_rows(self, nz, vals, n: int, sparse: bool, vmin=None, vmax=None) -> tuple[int, bool]:
        """A VEC3 float accessor for one morph target that is zero but for rows ``nz``
        (ascending, each above the threshold) = ``vals`` (float32); sparse when that is
        smaller. ``vmin``/``vmax``: ``vals.min(0)``/``.max(0)`` when the caller has them."""
        if len(nz) == 0:
            # No bufferView and no sparse: glTF defines the accessor as all zeros.
            acc = {"componentType": FLOAT, "count": n, "type": "VEC3",
                   "min": [0.0, 0.0, 0.0], "max": [0.0, 0.0, 0.0]}
            self.g["accessors"].append(acc)
            return len(self.g["accessors"]) - 1, True
        if sparse and len(nz) * 16 < n * 12:
            lo = vals.min(0) if vmin is None else vmin
            hi = vals.max(0) if vmax is None else vmax
            if len(nz) < n:
                lo, hi = np.minimum(lo, 0), np.maximum(hi, 0)
            acc = {"componentType": FLOAT, "count": n, "type": "VEC3",
                   "min": lo.tolist(), "max": hi.tolist(),  # float32: exact, as _num
                   "sparse": {"count": int(len(nz)),
                              "indices": {"bufferView": self.view(np.asarray(nz, np.uint32).tobytes()),
                                          "componentType": UINT},
                              "values": {"bufferView": self.view(vals.tobytes())}}}
            self.g["accessors"].append(acc)
            return len(self.g["accessors"]) - 1, True
        d = np.zeros((n, 3), np.float32)
        d[nz] = vals
        return self.accessor(d, FLOAT, "VEC3", ARRAY_BUFFER, minmax=True), False

    def morph_many(self, rows, n: int, sparse: bool) -> list:
        """``[morph_rows(nz, vals, n, sparse, lo, hi) for nz, vals, lo, hi in rows]``, the same
        accessors and bytes: the sparse ones (nearly all) with their bounds clamped at 0 in one
        operation and their indices and values written straight from the arrays."""
        fast = [i for i, r in enumerate(rows) if len(r[0]) and sparse and len(r[0]) * 16 < n * 12]
        # len(nz) < n in every sparse one: the bounds always take in the implicit zeros
        lo = [rows[i][2] if rows[i][2] is not None else rows[i][1].min(0) for i in fast]
        hi = [rows[i][3] if rows[i][3] is not None else rows[i][1].max(0) for i in fast]
        lo = np.minimum(np.asarray(lo, np.float32).reshape(-1, 3), 0).tolist()
        hi = np.maximum(np.asarray(hi, np.float32).reshape(-1, 3), 0).tolist()
        bounds = dict(zip(fast, zip(lo, hi)))
        accessors, views, out = self.g["accessors"], self.g["bufferViews"], []
        for i, (nz, vals, vmin, vmax) in enumerate(rows):
            b = bounds.get(i)
            if b is None:
                out.append(self.morph_rows(nz, vals, n, sparse, vmin, vmax))
                continue
            nz = np.asarray(nz, np.uint32)
            iv = len(views)
            for data in (nz, vals):  # as view(): 4-byte aligned (both sizes are multiples of 4)
                pad = (-self.bin.tell()) % 4
                if pad:
                    self.bin.write(b"\0" * pad)
                views.append({"buffer": 0, "byteOffset": self.bin.tell(), "byteLength": data.nbytes})
                self.bin.write(np.ascontiguousarray(data).data)
            accessors.append({"componentType": FLOAT, "count": n, "type": "VEC3", "min": b[0], "max": b[1],
                              "sparse": {"count": int(len(nz)), "indices": {"bufferView": iv, "componentType": UINT},
                                         "values": {"bufferView": iv + 1}}})
            out.append((len(accessors) - 1, True))
        return out

    def glb(self) -> bytes:
        """The GLB file: header, JSON chunk, binary chunk."""
        pad = (-self.bin.tell()) % 4
        self.bin.write(b"\0" * pad)
        size = self.bin.tell()
        self.g["buffers"] = [{"byteLength": size}]
        try:  # numpy values left in the JSON (rig extras) are converted as they are met
            js = json.dumps(self.g, separators=(",", ":"), check_circular=False, default=json_default)
        except TypeError:  # a key json cannot take (a numpy integer): convert the whole tree
            js = json.dumps(jsonable(self.g), separators=(",", ":"), check_circular=False)
        js = js.encode("utf-8")
        js += b" " * ((-len(js)) % 4)
        total = 12 + 8 + len(js) + 8 + size
        with self.bin.getbuffer() as data:  # the chunk joined straight from the buffer (one copy)
            return b"".join([struct.pack("<4sII", b"glTF", 2, total),
                             struct.pack("<I4s", len(js), b"JSON"), js,
                             struct.pack("<I4s", size, b"BIN\0"), data])

def _num(x) -> float:
    """``x`` rounded to float32, as a JSON number."""
    return float(np.float32(x))

def mat4(T) -> list:
    """A 4x4 matrix as glTF lists it (16 floats, column-major)."""
    return [float(x) for x in np.asarray(T, float).T.reshape(-1)]  # column-major
