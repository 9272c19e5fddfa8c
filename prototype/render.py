"""A small CPU renderer: one Embree ray per pixel, smooth Lambert/Blinn shading, textures.

Every PNG the project writes (prototype sheets, previews, animation frames, the simulator's
shaded reflectance when a mesh has no texture) comes from here, so there is no GPU or display
dependency. Ray casting rather than rasterising keeps it short and lets Embree do the work.

Examples
--------
>>> import trimesh
>>> from prototype.render import render
>>> s = trimesh.creation.icosphere(3, radius=50)
>>> img = render([{"vertices": s.vertices, "faces": s.faces, "color": (0.8, 0.6, 0.5)}],
...              view="three_quarter", size=(64, 64))
>>> img.shape, img.dtype
((64, 64, 3), dtype('uint8'))
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from headfit.atomic import write_bytes
from headfit.rays import RayScene
from headfit.triangles import face_normals, vertex_normals

VIEWS = {"front": 0.0, "three_quarter": 35.0, "profile": 90.0, "left_profile": -90.0, "back": 180.0}
BACKGROUND = (0.93, 0.93, 0.94)


@dataclass
class Camera:
    """A pinhole camera looking at ``target`` from ``eye``; ``fov`` is the vertical angle (deg)."""

    eye: np.ndarray
    target: np.ndarray
    up: np.ndarray
    fov: float = 18.0

    def basis(self):
        f = self.target - self.eye
        f = f / np.linalg.norm(f)
        r = _cross(f, self.up)
        r = r / np.linalg.norm(r)
        u = _cross(r, f)
        return r, u, f

    def rays(self, width: int, height: int):
        """Ray origins and unit directions for every pixel centre, row-major from the top-left."""
        o, d = self.eye, self.directions(width, height)
        return np.ascontiguousarray(np.broadcast_to(o, d.shape)), d

    def directions(self, width: int, height: int, pixels=None) -> np.ndarray:
        """Unit ray directions (width·height, 3) float32 (what Embree takes) of every pixel
        centre, row-major from the top-left; all rays start at ``eye``. ``pixels``: only these
        (flat row-major indices), in their order."""
        r, u, f = (np.asarray(a, np.float32) for a in self.basis())
        t = np.tan(np.radians(self.fov) / 2)
        aspect = width / height
        xs = (((np.arange(width) + 0.5) / width * 2 - 1) * t * aspect).astype(np.float32)
        ys = ((1 - (np.arange(height) + 0.5) / height * 2) * t).astype(np.float32)
        # x r + y u + f; r, u, f are orthonormal, so its length is sqrt(1 + x² + y²). Each
        # coordinate over the pixel grid (contiguous, separable), then interleaved.
        if pixels is None:
            xs, ys = xs[None, :], ys[:, None]  # the whole grid
        else:  # only these pixels: the same operations on their own x and y
            row, col = np.divmod(pixels, width)
            xs, ys = np.take(xs, col), np.take(ys, row)
        inv = 1 / np.sqrt(1 + ys ** 2 + xs ** 2)
        n = width * height if pixels is None else len(pixels)
        d = np.empty((n, 3), np.float32)
        for c in range(3):
            d[:, c] = ((xs * r[c] + (ys * u[c] + f[c])) * inv).ravel()
        return d

    def project(self, points, width: int, height: int):
        """Pixel coordinates (x, y; origin top-left) of 3D points, and their depth."""
        r, u, f = self.basis()
        p = np.asarray(points, float) - self.eye
        z = p @ f
        t = np.tan(np.radians(self.fov) / 2)
        aspect = width / height
        x = (p @ r) / z / (t * aspect)
        y = (p @ u) / z / t
        return np.stack([(x + 1) / 2 * width, (1 - y) / 2 * height], axis=-1), z


def orbit_camera(vertices, view="front", pitch: float = 0.0, fov: float = 18.0, margin: float = 1.08,
                 target=None, up=(0.0, 1.0, 0.0), forward=(0.0, 0.0, 1.0)) -> Camera:
    """Camera that frames ``vertices`` from a yaw angle about the vertical axis.

    ``view`` is a name in :data:`VIEWS` or a yaw in degrees; positive yaw moves the camera
    towards the subject's left (+x), so ``"three_quarter"`` shows the left cheek. The head frame
    is +y up, looking along +z, so yaw 0 looks at the face.
    """
    yaw = VIEWS[view] if isinstance(view, str) else float(view)
    v = np.asarray(vertices, float)
    # column by column: numpy's min/max down the long axis of an (N, 3) array is much slower
    lo = np.array([v[:, i].min() for i in range(3)])
    hi = np.array([v[:, i].max() for i in range(3)])
    c = (lo + hi) / 2 if target is None else np.asarray(target, float)
    up = np.asarray(up, float)
    fwd = np.asarray(forward, float)
    side = _cross(up, fwd)
    a, b = np.radians(yaw), np.radians(pitch)
    d = np.cos(b) * (np.cos(a) * fwd + np.sin(a) * side) + np.sin(b) * up
    # Fit the points' extent as seen from this direction (a bounding sphere leaves a tall head
    # small in the frame): the nearest points must still fit inside the view cone.
    cam = Camera(eye=c + d, target=c, up=up, fov=fov)
    r_, u_, f_ = cam.basis()
    p = v - c
    x, y, z = p @ r_, p @ u_, -(p @ f_)  # z: towards the camera
    t = np.tan(np.radians(fov) / 2)
    dist = margin * np.max(np.maximum(np.abs(x), np.abs(y)) / t + z)
    dist = max(dist, 1e-6 + np.max(z) * 1.01)
    return Camera(eye=c + dist * d, target=c, up=up, fov=fov)


def _cross(a, b) -> np.ndarray:
    """``np.cross`` of two 3-vectors (the same products and differences, without its per-call
    set-up, which dominates for one pair of vectors)."""
    a0, a1, a2 = np.asarray(a, float).tolist()
    b0, b1, b2 = np.asarray(b, float).tolist()
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def _merge(meshes):
    verts, faces, offsets = [], [], [0]
    for m in meshes:
        v = np.asarray(m["vertices"], float)
        f = np.asarray(m["faces"], np.int64)
        faces.append(f + sum(len(x) for x in verts))
        verts.append(v)
        offsets.append(offsets[-1] + len(f))
    return np.concatenate(verts), np.concatenate(faces), np.array(offsets)


def _vertex_normals(v, f):
    """Unit vertex normals and the (unnormalised) face normals, for smooth and flat shading."""
    fn = face_normals(v, f)
    return vertex_normals(v, f, fn), fn


def _sample_texture(tex, uv):
    import cv2  # lazy: cv2 is heavy and only texture sampling and PNG output need it

    tex = np.asarray(tex, np.float32)
    h, w = tex.shape[:2]
    n = len(uv)
    # cv2.remap limits map sides to 32767: lay the samples out as rows of 1024
    cols = 1024
    rows = -(-n // cols)
    mx = np.zeros(rows * cols, np.float32)
    my = np.zeros(rows * cols, np.float32)
    mx[:n] = uv[:, 0] * w - 0.5
    my[:n] = (1 - uv[:, 1]) * h - 0.5
    out = cv2.remap(tex, mx.reshape(rows, cols), my.reshape(rows, cols), interpolation=cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REFLECT)
    out = out.reshape(-1, tex.shape[2] if tex.ndim == 3 else 1)[:n]
    return np.repeat(out, 3, axis=1) if out.shape[1] == 1 else out[:, :3]


def _footprint(vertices, fT, camera, width, height):
    """Flat indices of the pixels whose centre can lie in the projection of a face (``fT``:
    3 × M corners; None: every pixel). A ray that hits a triangle passes through its
    projection, so no hit lies outside: the rest is background. The faces' boxes
    (:func:`_pixel_boxes`) follow the silhouette, unlike a convex hull (~9% fewer rays)."""
    xy, z = camera.project(vertices, width, height)
    if not len(fT[0]) or not (z > 0).all() or not np.isfinite(xy).all():
        return None
    return np.flatnonzero(_cover(width, height, [_pixel_boxes(xy, fT, width, height)]))


def prepare(meshes):
    """Merge meshes and build their Embree scene once, for several :func:`render` calls of the
    same geometry (views from different sides)."""
    meshes = [m for m in meshes if len(m["faces"])]
    v, f, offsets = _merge(meshes)
    # what is rendered is nearly always a head of the prototype's topology (views, expressions)
    return {"meshes": meshes, "v": v, "f": f, "offsets": offsets, "scene": RayScene(v, f, shared_faces=True)}


def _shading_data(pre):
    """What shading needs of a prepared scene, once per scene (single precision): per merged
    vertex its unit normal and uv coordinate-major (``attr``, (5, V): nx, ny, nz, u, v; zero uv
    for meshes without), the face corners coordinate-major, face normals of the flat meshes,
    each face's mesh."""
    sd = pre.get("shading")
    if sd is None:
        meshes, v, f, offsets = pre["meshes"], pre["v"], pre["f"], pre["offsets"]
        vn, fn = _vertex_normals(v, f)
        attr = np.zeros((5, len(v)), np.float32)
        attr[:3] = vn.T
        v_off = np.cumsum([0] + [len(m["vertices"]) for m in meshes])
        for k, m in enumerate(meshes):
            if m.get("texture") is not None and m.get("uv") is not None:
                attr[3:, v_off[k]:v_off[k + 1]] = np.asarray(m["uv"], float).T
        flat = np.array([bool(m.get("flat", False)) for m in meshes])
        sd = pre["shading"] = {
            "attr": attr, "fn": fn.astype(np.float32) if flat.any() else None, "flat": flat,
            "fT": np.ascontiguousarray(f.T, np.int32), "v_offsets": v_off,
            "face_mesh": np.repeat(np.arange(len(meshes)), np.diff(offsets)).astype(np.int32)}
    return sd


def render(meshes, view="front", size=(512, 512), pitch: float = 0.0, camera: Camera | None = None,
           supersample: int = 2, light=(0.35, 0.45, 1.0), background=BACKGROUND, fov: float = 18.0,
           specular: float = 0.08, return_camera: bool = False, prepared=None):
    """Render meshes to an RGB image.

    Parameters
    ----------
    meshes : list of dict
        Each with ``vertices`` (N, 3) and ``faces`` (M, 3); colour from ``texture`` (H, W, 3)
        float [0, 1] + ``uv`` (N, 2), or per-vertex ``colors`` (N, 3), or a flat ``color``.
        Optional ``flat=True`` for faceted shading, ``specular`` to override.
    view : str or float
        ``"front"``, ``"three_quarter"``, ``"profile"`` or a yaw angle in degrees.
    size : (width, height)
    camera : Camera, optional
        Overrides ``view``/``pitch``; otherwise the camera frames all meshes.
    supersample : int
        Rays per pixel along each axis (anti-aliasing).
    prepared : dict, optional
        :func:`prepare` of the same ``meshes``, to reuse its Embree scene across views.

    Returns
    -------
    image : (height, width, 3) uint8
    """
    import cv2  # lazy: cv2 is heavy and only texture sampling and PNG output need it

    w, h = size
    meshes = [m for m in meshes if len(m["faces"])] if prepared is None else prepared["meshes"]
    if camera is None:  # framing all meshes (prepare() has their vertices merged already)
        allv = np.concatenate([np.asarray(m["vertices"]) for m in meshes]) if prepared is None else prepared["v"]
        camera = orbit_camera(allv, view, pitch, fov)
    W, H = w * supersample, h * supersample
    pre = prepare(meshes) if prepared is None else prepared
    # Shading is single precision, on the hit pixels only; rays only where a hit can be.
    idx, c = _trace(pre, camera, W, H, _footprint(pre["v"], _shading_data(pre)["fT"], camera, W, H), light, specular)
    bg = np.asarray(background, np.float32)
    out = None
    if supersample == 1:  # straight to bytes: the background is one colour
        out = _background_bytes(bg, H * W)
        if len(idx):
            _put_bytes(out, idx, c)
    if out is None:
        img = np.empty((H * W, 3), np.float32)
        img[:] = np.clip(bg, 0, 1)
        if len(idx):
            img[idx] = c
        img = cv2.resize(img.reshape(H, W, 3), (w, h), interpolation=cv2.INTER_AREA)
        out = (img * 255 + 0.5).astype(np.uint8)
    out = out.reshape(h, w, 3)
    return (out, camera) if return_camera else out


def _trace(pre, camera, W, H, pixels, light, specular):
    """Cast the rays of ``pixels`` (flat row-major indices of a W × H image; None: all) into
    the scene of :func:`prepare`'s ``pre`` and shade the hits.

    Returns
    -------
    idx : (n,) int
        The pixels whose ray hit.
    colour : (n, 3) float32
        Their colours in [0, 1] (None when nothing is hit).
    """
    sd = _shading_data(pre)
    meshes = pre["meshes"]
    d = camera.directions(W, H, pixels)
    tri, bu, bv = pre["scene"].first_raw(camera.eye, d)
    hits = np.flatnonzero(tri >= 0)  # positions in the cast rays
    idx = hits if pixels is None else pixels[hits]  # pixels
    if not len(idx):
        return idx, None
    key, fill = _lights(camera, light)
    fi = np.take(tri, hits)
    # Everything per hit is coordinate by coordinate on 1-D arrays: numpy's gathers and
    # products are fastest so (row gathers and (n, 3) broadcasts cost more).
    hit = _Hits(np.take(bu, hits), np.take(bv, hits), [np.take(sd["fT"][j], fi) for j in range(3)])
    attr = sd["attr"]
    n = [hit.interpolate(attr[x]) for x in range(3)]
    wi = np.take(sd["face_mesh"], fi)
    if sd["fn"] is not None:
        flat = np.flatnonzero(sd["flat"][wi])
        for x in range(3):
            n[x][flat] = sd["fn"][fi[flat], x]
    di = [np.take(d[:, x], hits) for x in range(3)]
    nL, nF, spec, back = _light_terms(n, di, key, fill)
    col = _hit_colours(meshes, sd, hit, wi, attr, len(idx))
    ks = np.take(np.array([m.get("specular", specular) for m in meshes], np.float32), wi)
    np.clip(nL, 0, None, out=nL)
    np.clip(nF, 0, None, out=nF)
    shade = 0.22 + 0.78 * nL
    shade += 0.25 * nF
    ks *= spec
    # inside surfaces (mouth, eye sockets) read as shadowed
    np.multiply(shade, np.float32(0.35), out=shade, where=back)
    np.multiply(ks, np.float32(0.35), out=ks, where=back)
    c = col
    c *= shade[:, None]
    c += ks[:, None]
    np.clip(c, 0, 1, out=c)
    return idx, c


def _lights(camera, light):
    """The key light ``light`` (camera space: right, up, towards the viewer) and the fixed fill
    light as float32 unit vectors in the world."""
    r, u, fwd = camera.basis()
    key = light[0] * r + light[1] * u - light[2] * fwd
    key = (key / np.linalg.norm(key)).astype(np.float32)
    fill = -0.6 * r + 0.2 * u - 0.5 * fwd
    fill = (fill / np.linalg.norm(fill)).astype(np.float32)
    return key, fill


class _Hits:
    """The hits' barycentric coordinates and their triangles' corners (vertex numbers of the
    merged scene), for interpolating per-vertex attributes."""

    def __init__(self, b1, b2, corners):
        self.b0, self.b1, self.b2 = 1 - b1 - b2, b1, b2
        self.corners = corners

    def interpolate(self, row):
        """Barycentric interpolation of one per-vertex attribute ``row``."""
        x = self.b0 * np.take(row, self.corners[0])
        x += self.b1 * np.take(row, self.corners[1])
        x += self.b2 * np.take(row, self.corners[2])
        return x


def _dot(p, q):
    return p[0] * q[0] + p[1] * q[1] + p[2] * q[2]


def _light_terms(n, di, key, fill):
    """Per hit: n·key and n·fill (unit ``n``), the Blinn specular term and whether the ray sees
    the inside of the surface (shaded with the flipped normal)."""
    inv = 1 / np.maximum(np.sqrt(_dot(n, n)), np.float32(1e-12))
    nd = _dot(n, di)
    nd *= inv
    nL = _dot(n, key)
    nL *= inv
    nF = _dot(n, fill)
    nF *= inv
    back = nd > 0  # the inside of a surface: shade it with the flipped normal
    nd = -np.abs(nd)
    np.negative(nL, out=nL, where=back)
    np.negative(nF, out=nF, where=back)
    # Blinn half vector L − d (d is unit): n·(L − d) / |L − d|, |L − d|² = 2 − 2 L·d
    spec = nL - nd
    spec /= np.sqrt(np.maximum(2 - 2 * _dot(di, key), np.float32(1e-12)))
    np.clip(spec, 0, None, out=spec)
    for _ in range(3):  # ** 8 by squaring, then ** 5: ** 40 without the slow general power
        spec *= spec
    spec = spec * spec * spec * spec * spec
    return nL, nF, spec, back


def _hit_colours(meshes, sd, hit: _Hits, wi, attr, count: int):
    """The unlit colour (count, 3) float32 of every hit: its mesh's texture, vertex colours or
    flat colour (``wi``: the mesh of each hit)."""
    # The textured mesh with the most hits is sampled at every hit (no gather and scatter
    # of its share); the other meshes then overwrite their own hits.
    textured = [m.get("texture") is not None and m.get("uv") is not None for m in meshes]
    counts = np.bincount(wi, minlength=len(meshes))
    base = max((k for k in range(len(meshes)) if textured[k]), key=lambda k: counts[k], default=None)
    uv = None
    if base is not None:
        uv = np.stack([hit.interpolate(attr[3]), hit.interpolate(attr[4])], axis=1)
        col = _sample_texture(meshes[base]["texture"], uv)
    else:
        col = np.empty((count, 3), np.float32)
    # the other meshes' hits picked out of the few that are not the base's (one pass over all)
    rest = np.flatnonzero(wi != base) if base is not None else np.arange(len(wi))
    w_rest = np.take(wi, rest)
    for k, m in enumerate(meshes):
        if k == base or not counts[k]:
            continue
        sel = np.take(rest, np.flatnonzero(w_rest == k))
        if textured[k]:
            col[sel] = _sample_texture(m["texture"], uv[sel])
        elif m.get("colors") is not None:
            mc = [c[sel] - sd["v_offsets"][k] for c in hit.corners]  # the mesh's own vertex numbers
            cols = np.asarray(m["colors"], np.float32)
            col[sel] = (hit.b0[sel, None] * cols[mc[0]] + hit.b1[sel, None] * cols[mc[1]]
                        + hit.b2[sel, None] * cols[mc[2]])
        else:
            col[sel] = m.get("color", (0.78, 0.62, 0.54))
    return col


def render_pose(meshes, base, image, view="front", pitch: float = 0.0, fov: float = 18.0,
                light=(0.35, 0.45, 1.0), background=BACKGROUND, specular: float = 0.08):
    """:func:`render` of ``meshes`` at ``supersample=1`` and the size of ``image``, where
    ``meshes`` are a pose of :func:`prepare`'s ``base`` (the same meshes, vertices moved) and
    ``image`` is ``base`` rendered with the same arguments: only the pixels the movement can
    change are cast and shaded again.

    A ray that meets no changed face — one with a moved corner, or a corner whose normal a
    moved neighbour turned — in either pose has the same first hit in both: the same
    unchanged triangle, in single precision about the same centre, or nothing. Its pixel
    keeps its colour. So only the pixels under a changed face's projection, in ``base`` or in
    the pose, are cast again. When the framing differs (the pose moved the bounding box or
    the camera) every pixel is rendered.

    Returns
    -------
    image : (height, width, 3) uint8
    """
    H, W = image.shape[:2]
    meshes = [m for m in meshes if len(m["faces"])]
    pre = None
    if len(meshes) == len(base["meshes"]) and all(map(_same_but_vertices, meshes, base["meshes"])):
        v = np.concatenate([np.asarray(m["vertices"], float) for m in meshes])
        camera = orbit_camera(v, view, pitch, fov)
        pre = {"meshes": meshes, "v": v, "f": base["f"], "offsets": base["offsets"],
               "scene": RayScene(v, base["f"], rows=base["scene"].rows)}
        xy, z = camera.project(v, W, H)
        xy0, z0 = camera.project(base["v"], W, H)
    if (pre is None or not np.array_equal(camera.eye, orbit_camera(base["v"], view, pitch, fov).eye)
            or not np.array_equal(pre["scene"].centre, base["scene"].centre) or (z <= 0).any() or (z0 <= 0).any()):
        return render(meshes, view, (W, H), pitch, supersample=1, light=light, background=background, fov=fov,
                      specular=specular, prepared=pre)
    sd, sd0 = _shading_data(pre), _shading_data(base)
    changed = (v != base["v"]).any(1) | (sd["attr"] != sd0["attr"]).any(0)
    fT = sd["fT"]
    faces = np.flatnonzero(changed[fT[0]] | changed[fT[1]] | changed[fT[2]])
    px = np.flatnonzero(_cover(W, H, [_pixel_boxes(p, fT, W, H, faces) for p in (xy, xy0)]))
    idx, c = _trace(pre, camera, W, H, px, light, specular)
    out = image.reshape(H * W, 3).copy()
    np.put(out.view("V3").reshape(-1), px, _background_bytes(np.asarray(background, np.float32), 1).view("V3"))
    if len(idx):
        _put_bytes(out, idx, c)
    return out.reshape(H, W, 3)


def _same_but_vertices(a, b) -> bool:
    """Two mesh dicts alike but for their vertices (the same faces, colours, textures)."""
    if a.keys() != b.keys() or len(a["vertices"]) != len(b["vertices"]):
        return False
    for k in a:
        x, y = a[k], b[k]
        if k == "vertices" or x is y:
            continue
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if not np.array_equal(x, y):
                return False
        elif x != y:
            return False
    return True


#: How far outside a face's projected corners (pixels) a ray may still hit it: Embree's single
#: precision puts a hit ~1e-4 px from the exact triangle at most.
_BOX_MARGIN = 0.1


def _pixel_boxes(xy, fT, W, H, faces=None):
    """Per face (of ``fT``, 3 × M corners; or only ``faces``) the pixel rows ``y0..y1`` and
    columns ``x0..x1`` (inclusive, within the W × H image) whose centres can lie in its
    projection (``xy``: the projected vertices): the corners' box, :data:`_BOX_MARGIN` wider.
    A face off the image has an empty box (y0 > y1 or x0 > x1)."""
    corners = fT if faces is None else fT[:, faces]
    out = []
    for a, n in ((xy[:, 1], H), (xy[:, 0], W)):
        a = np.take(a, corners)
        # the centre of pixel (r, c) is at (c + 0.5, r + 0.5)
        out.append(np.clip(np.ceil(a.min(0) - (0.5 + _BOX_MARGIN)), 0, n).astype(np.int64))
        out.append(np.clip(np.floor(a.max(0) - (0.5 - _BOX_MARGIN)), -1, n - 1).astype(np.int64))
    return out


def _cover(W, H, boxes):
    """(H, W) bool: the pixels in any of the boxes (lists of :func:`_pixel_boxes`)."""
    import cv2  # lazy: cv2 is heavy and only texture sampling and PNG output need it

    # +1 / -1 at the corners of each box, summed down and across: the count of boxes over
    # each pixel (no loop over boxes)
    y0, y1, x0, x1 = (np.concatenate(a) for a in zip(*boxes))
    ok = (y0 <= y1) & (x0 <= x1)
    y0, y1, x0, x1 = y0[ok], y1[ok] + 1, x0[ok], x1[ok] + 1
    n = W + 1
    at = np.concatenate([y0 * n + x0, y1 * n + x1, y0 * n + x1, y1 * n + x0])
    sign = np.repeat(np.array([1.0, 1.0, -1.0, -1.0]), len(y0))
    d = np.bincount(at, sign, (H + 1) * n).reshape(H + 1, n).astype(np.float32)
    # small integers: exact in single precision; OpenCV's sums beat two cumsums
    return cv2.integral(d, sdepth=cv2.CV_32F)[1:H + 1, 1:W + 1] > 0.5


def _background_bytes(bg, n):
    """``n`` pixels of the colour ``bg`` as (n, 3) uint8."""
    px = (np.clip(bg, 0, 1) * 255 + 0.5).astype(np.uint8)
    # one repeated 3-byte pattern rather than broadcasting the colour into the rows
    return np.frombuffer(bytearray(px.tobytes() * n), np.uint8).reshape(n, 3)


def _put_bytes(out, idx, c):
    """Write colours ``c`` (n, 3) float in [0, 1] into the pixels ``idx`` of ``out`` (P, 3) uint8
    (``c`` is scaled in place)."""
    c *= 255
    c += 0.5
    # pixels as 3-byte items: one memcpy each instead of a strided row scatter
    np.put(out.view("V3").reshape(-1), idx, c.astype(np.uint8).view("V3").reshape(-1))


def contact_sheet(images, labels=None, cols: int = 4, pad: int = 6, background=255):
    """Tile equally sized uint8 images into one sheet with a label under each."""
    import cv2  # lazy: cv2 is heavy and only texture sampling and PNG output need it

    images = [np.asarray(i) for i in images]
    h, w = images[0].shape[:2]
    label_h = 22 if labels else 0
    rows = -(-len(images) // cols)
    sheet = np.full((rows * (h + label_h + pad) + pad, cols * (w + pad) + pad, 3), background, np.uint8)
    for k, im in enumerate(images):
        r, c = divmod(k, cols)
        y, x = pad + r * (h + label_h + pad), pad + c * (w + pad)
        sheet[y:y + h, x:x + w] = im[..., :3]
        if labels:
            cv2.putText(sheet, str(labels[k]), (x + 4, y + h + 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (30, 30, 30), 1,
                        cv2.LINE_AA)
    return sheet


def save_png(path, image) -> None:
    """Write an RGB uint8 image as PNG atomically."""
    import cv2  # lazy: cv2 is heavy and only texture sampling and PNG output need it

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(np.asarray(image)[..., ::-1]))
    if not ok:  # pragma: no cover
        raise RuntimeError(f"could not encode PNG for {path}")
    write_bytes(path, buf.tobytes())
