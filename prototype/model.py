"""The generic head: ``Prototype`` and ``Part`` dataclasses, and the versioned asset format.

Asset folder (see prototype/README.md):

* ``prototype.json``: ``format`` ("headfit-prototype"), ``version``, ``name``, ``units``,
  ``counts``, ``landmarks`` (name -> {"triangle", "barycentric"}), ``masks`` (names),
  ``parts`` (name -> {"attach", "color", "texture"}), ``texture`` (file or null), ``rig``
  (the rig's own JSON, or null), ``build`` (generator facts);
* ``arrays.npz``: ``vertices`` (N, 3) float64, ``faces`` (M, 3) int32, ``uv`` (N, 2) float32,
  ``mask_<name>`` (N,) bool, ``landmark_triangles`` (L,) int32 and ``landmark_barycentric``
  (L, 3) float64 in the order of ``prototype.json``'s ``landmarks``, ``part_<name>_vertices``,
  ``part_<name>_faces``, optional ``part_<name>_uv``;
* optional PNG textures (``skin.png``, ``eye.png``).
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from headfit.atomic import output_dir
from headfit.errors import HeadfitError
from headfit.triangles import closest_point
from prototype.rig import Rig

FORMAT = "headfit-prototype"
VERSION = 1


@dataclass
class Part:
    """A rigid part of the head: eyeball, teeth row, mouth socket."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray | None
    color: tuple | None
    attach: str                    # "skull" | "jaw" | "eye_L" | "eye_R"
    texture: np.ndarray | None = None  # e.g. the eyeballs' iris and pupil, in the part's UVs
    #: (n,) share of the jaw's motion per vertex, for a skull-attached part that stretches as the
    #: mouth opens (the mouth socket: its floor goes with the jaw, its roof stays); None: rigid
    jaw_weight: np.ndarray | None = None

    def posed(self, transforms: dict) -> np.ndarray:
        """The vertices under the rig's part transforms (:meth:`prototype.rig.BoundRig.part_transforms`):
        the attach node's rigid motion, and with :attr:`jaw_weight` each vertex that share of the
        jaw's (a linear blend of skull and jaw, as glTF skinning does it).

        >>> p = Part("p", np.array([[0.0, 0, 0], [0, -10, 0]]), np.zeros((0, 3), int), None, None, "skull",
        ...          jaw_weight=np.array([0.0, 1.0]))
        >>> down = np.eye(4); down[1, 3] = -5.0
        >>> p.posed({"jaw": down}).tolist()
        [[0.0, 0.0, 0.0], [0.0, -15.0, 0.0]]
        """
        v = np.asarray(self.vertices, float)
        T = transforms.get(self.attach)
        if T is not None:
            v = v @ T[:3, :3].T + T[:3, 3]
        J = transforms.get("jaw") if self.jaw_weight is not None and self.attach != "jaw" else None
        if J is not None:
            w = np.asarray(self.jaw_weight, float)[:, None]
            v = v + w * (v @ J[:3, :3].T + J[:3, 3] - v)
        return v


@dataclass
class Prototype:
    """The generic head every scan is adapted to (mm, +y up, looking along +z)."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    masks: dict
    landmark_tri: dict
    parts: dict = field(default_factory=dict)
    rig: object = None
    texture: np.ndarray | None = None
    units: str = "mm"

    def landmarks(self, vertices=None) -> dict:
        """Evaluate the landmark surface points on ``vertices`` (default: the skin's own).

        Each landmark is a triangle and barycentric coordinates, so it follows any deformation
        of the skin that keeps the triangles.
        """
        v = self.vertices if vertices is None else np.asarray(vertices, float)
        if len(self.landmark_tri) == 0:
            return {}
        names = list(self.landmark_tri)
        tri = np.array([self.landmark_tri[n][0] for n in names], np.int64)
        bary = np.array([self.landmark_tri[n][1] for n in names], float)
        pts = np.einsum("ij,ijk->ik", bary, v[self.faces[tri]])
        return {n: pts[i] for i, n in enumerate(names)}


# Two triangles whose closest points lie within this fraction of the mesh's bounding-box
# diagonal of the smallest distance tie (0.4 nm on the default head): far above the rounding of
# a closest-point computation (~1e-14 mm there), far below any distance that matters.
TIE_TOL = 1e-9


def closest_surface_points(vertices, faces, points, tol: float = TIE_TOL):
    """Closest point on the mesh ``(vertices, faces)`` to each of ``points``, with no ties.

    Rule: every triangle whose closest point is within ``tol`` × (bounding-box diagonal) of the
    smallest distance is a candidate, and the candidate with the **lowest triangle index** wins.
    A plain closest-point query breaks such ties by rounding noise and candidate order (an R-tree's,
    an argsort's), which differ between library versions: on a mirror-symmetric head a point on the
    midline is equally close to two mirrored triangles (the nasion: at ±0.045 mm across the midline),
    and a point on an edge or a vertex lies on every triangle around it. The default prototype
    numbers the subject's right half first, so its midline ties land on the right (−x).

    Parameters
    ----------
    vertices : (N, 3) array_like
    faces : (M, 3) array_like of int
    points : (K, 3) array_like
    tol : float
        Tie tolerance, relative to the bounding-box diagonal of ``vertices``.

    Returns
    -------
    closest : (K, 3) float64
        The closest surface points (on the chosen triangles).
    tri : (K,) int64
        The chosen triangles.
    """
    v = np.asarray(vertices, float)
    f = np.asarray(faces, np.int64)
    x = np.atleast_2d(np.asarray(points, float))
    used = v[np.unique(f)]
    eps = tol * max(float(np.linalg.norm(used.max(0) - used.min(0))), 1e-300)
    corners = v[f]
    cen = corners.mean(axis=1)
    # any point of a triangle is within R of its centroid (R = the largest centroid-to-corner
    # distance), so a triangle within d + eps of x has its centroid within d + eps + R
    R = float(np.sqrt(((corners - cen[:, None, :]) ** 2).sum(axis=2).max(initial=0.0)))
    closest = np.empty((len(x), 3))
    tri = np.empty(len(x), np.int64)
    for k, p in enumerate(x):  # brute force over pruned candidates: a few points, ~10k triangles
        d = float(np.sqrt(((used - p) ** 2).sum(axis=1).min()))  # nearest vertex: bounds the distance
        cand = np.flatnonzero(((cen - p) ** 2).sum(axis=1) <= ((d + eps + R) * (1 + 1e-9)) ** 2)
        q = closest_point(corners[cand], np.broadcast_to(p, (len(cand), 3)))
        dist = np.sqrt(((q - p) ** 2).sum(axis=1))
        best = np.flatnonzero(dist <= dist.min() + eps)[0]  # cand is ascending: the lowest index
        closest[k], tri[k] = q[best], cand[best]
    return closest, tri


def landmark_tri_from_points(vertices, faces, points: dict) -> dict:
    """name -> (triangle, barycentric) of the skin point closest to each 3D point.

    The triangle follows :func:`closest_surface_points`' rule (ties go to the lowest triangle
    index), so the result does not depend on the library versions' rounding.
    """
    import trimesh  # lazy: trimesh is heavy; loading a prototype needs none

    names = list(points)
    v = np.asarray(vertices, float)
    f = np.asarray(faces, np.int64)
    q = np.array([points[n] for n in names], float).reshape(-1, 3)
    closest, tri = closest_surface_points(v, f, q)
    bary = trimesh.triangles.points_to_barycentric(v[f[tri]], closest)
    bary = np.clip(bary, 0.0, 1.0)
    bary /= bary.sum(axis=1, keepdims=True)
    return {n: (int(tri[i]), tuple(float(b) for b in bary[i])) for i, n in enumerate(names)}


def _png_bytes(img: np.ndarray) -> bytes:
    import cv2  # lazy: cv2 is heavy and only the texture PNG needs it

    u8 = np.clip(np.round(np.asarray(img, np.float32) * 255.0), 0, 255).astype(np.uint8)
    ok, buf = cv2.imencode(".png", u8[:, :, ::-1], [cv2.IMWRITE_PNG_COMPRESSION, 9])
    if not ok:
        raise HeadfitError("could not encode a PNG texture")
    return buf.tobytes()


def _read_png(path: Path) -> np.ndarray:
    import cv2  # lazy: cv2 is heavy and only the texture PNG needs it

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise HeadfitError("cannot read the texture image", path=path)
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    img = img[:, :, :3][:, :, ::-1]
    scale = 65535.0 if img.dtype == np.uint16 else 255.0
    return (img.astype(np.float32) / scale).copy()


def save(proto: Prototype, folder, extra_textures: dict | None = None, build_info: dict | None = None):
    """Write ``proto`` as a versioned asset folder (atomically: the folder appears whole).

    ``extra_textures`` maps part names to (H, W, 3) float images stored as ``<name>.png`` and
    referenced from the part's ``texture`` entry (eyeballs' iris and pupil).
    """
    extra_textures = extra_textures or {}
    names = list(proto.landmark_tri)
    arrays = {
        "vertices": np.asarray(proto.vertices, np.float64),
        "faces": np.asarray(proto.faces, np.int32),
        "uv": np.asarray(proto.uv, np.float32),
        "landmark_triangles": np.array([proto.landmark_tri[n][0] for n in names], np.int32),
        "landmark_barycentric": np.array([proto.landmark_tri[n][1] for n in names], np.float64).reshape(-1, 3),
    }
    for k, m in proto.masks.items():
        arrays[f"mask_{k}"] = np.asarray(m, bool)
    parts_meta = {}
    tex_files = {}
    for name, p in proto.parts.items():
        arrays[f"part_{name}_vertices"] = np.asarray(p.vertices, np.float64)
        arrays[f"part_{name}_faces"] = np.asarray(p.faces, np.int32)
        if p.uv is not None:
            arrays[f"part_{name}_uv"] = np.asarray(p.uv, np.float32)
        if p.jaw_weight is not None:
            arrays[f"part_{name}_jaw_weight"] = np.asarray(p.jaw_weight, np.float32)
        tex = None
        for key, img in extra_textures.items():
            if key == name or (key == "eye" and name.startswith("eye_")):
                tex = f"{key}.png"
                tex_files[tex] = img
        if tex is None and getattr(p, "texture", None) is not None:
            # a loaded part keeps its own image; parts sharing one array share one file
            tex = next((f for f, im in tex_files.items() if im is p.texture), f"part_{name}.png")
            tex_files[tex] = p.texture
        parts_meta[name] = {"attach": p.attach, "color": list(p.color) if p.color is not None else None,
                            "texture": tex}
    rig_json = None
    if proto.rig is not None and hasattr(proto.rig, "to_json"):
        rig_json = proto.rig.to_json()
    meta = {
        "format": FORMAT,
        "version": VERSION,
        "name": proto.name,
        "units": proto.units,
        "frame": "+y up, looking along +z, subject's right is -x",
        "counts": {"vertices": int(len(proto.vertices)), "triangles": int(len(proto.faces)),
                   "landmarks": len(names)},
        "landmarks": {n: {"triangle": int(proto.landmark_tri[n][0]),
                          "barycentric": [float(b) for b in proto.landmark_tri[n][1]]} for n in names},
        "masks": list(proto.masks),
        "parts": parts_meta,
        "texture": "skin.png" if proto.texture is not None else None,
        "rig": rig_json,
        "build": build_info or {},
    }
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    with output_dir(folder, kind="prototype") as tmp:
        tmp = Path(tmp)
        (tmp / "prototype.json").write_text(json.dumps(meta, indent=1) + "\n")
        (tmp / "arrays.npz").write_bytes(buf.getvalue())
        if proto.texture is not None:
            (tmp / "skin.png").write_bytes(_png_bytes(proto.texture))
        for fn, img in tex_files.items():
            (tmp / fn).write_bytes(_png_bytes(img))


def load(folder, with_textures: bool = True, with_rig: bool = True) -> Prototype:
    """Read an asset folder written by :func:`save`; raises HeadfitError on bad input."""
    folder = Path(folder)
    jp = folder / "prototype.json"
    if not jp.is_file():
        raise HeadfitError("no prototype.json in the prototype folder", path=folder)
    try:
        meta = json.loads(jp.read_text())
    except (OSError, ValueError) as e:
        raise HeadfitError(f"prototype.json is not valid JSON ({e})", path=jp) from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise HeadfitError(f"not a headfit prototype (format {meta.get('format') if isinstance(meta, dict) else None!r})",
                           path=jp)
    if int(meta.get("version", -1)) > VERSION or int(meta.get("version", -1)) < 1:
        raise HeadfitError(f"prototype format version {meta.get('version')} is not supported (1..{VERSION})", path=jp)
    npz = folder / "arrays.npz"
    try:
        with np.load(npz) as z:
            arr = {k: z[k] for k in z.files}
    except (OSError, ValueError) as e:
        raise HeadfitError(f"cannot read arrays.npz ({e})", path=npz) from None
    try:
        V = arr["vertices"].astype(np.float64)
        F = arr["faces"].astype(np.int64)
        uv = arr["uv"].astype(np.float64)
        names = list(meta["landmarks"])
        lt = arr["landmark_triangles"]
        lb = arr["landmark_barycentric"]
        masks = {m: arr[f"mask_{m}"] for m in meta["masks"]}
    except KeyError as e:
        raise HeadfitError(f"arrays.npz lacks {e}", path=npz) from None
    if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3 or uv.shape != (len(V), 2):
        raise HeadfitError("arrays.npz has arrays of the wrong shape", path=npz)
    if F.size and (F.min() < 0 or F.max() >= len(V)):
        raise HeadfitError("a face refers to a vertex that does not exist", path=npz)
    if len(lt) != len(names) or (len(lt) and (lt.min() < 0 or lt.max() >= len(F))):
        raise HeadfitError("landmark table does not match the arrays", path=npz)
    landmark_tri = {n: (int(lt[i]), tuple(float(b) for b in lb[i])) for i, n in enumerate(names)}
    parts = {}
    part_images = {}  # both eyeballs share one image: decode it once
    for name, pm in meta.get("parts", {}).items():
        try:
            pv = arr[f"part_{name}_vertices"].astype(np.float64)
            pf = arr[f"part_{name}_faces"].astype(np.int64)
        except KeyError as e:
            raise HeadfitError(f"arrays.npz lacks {e}", path=npz) from None
        puv = arr.get(f"part_{name}_uv")
        ptex = None
        if with_textures and pm.get("texture") and puv is not None:
            if pm["texture"] not in part_images:
                part_images[pm["texture"]] = _read_png(folder / pm["texture"])
            ptex = part_images[pm["texture"]]
        jw = arr.get(f"part_{name}_jaw_weight")
        if jw is not None and jw.shape != (len(pv),):
            raise HeadfitError(f"part {name}: jaw weights do not match its vertices", path=npz)
        parts[name] = Part(name, pv, pf, None if puv is None else puv.astype(np.float64),
                           tuple(pm["color"]) if pm.get("color") is not None else None, pm["attach"], ptex,
                           None if jw is None else jw.astype(np.float64))
    texture = None
    if with_textures and meta.get("texture"):
        texture = _read_png(folder / meta["texture"])
    rig = None
    if with_rig and meta.get("rig") is not None:
        rig = Rig.from_json(meta["rig"], path=jp)
    return Prototype(meta.get("name", folder.name), V, F, uv, masks, landmark_tri, parts, rig, texture,
                     meta.get("units", "mm"))
