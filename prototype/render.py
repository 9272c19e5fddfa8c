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
        r = np.cross(f, self.up)
        r = r / np.linalg.norm(r)
        u = np.cross(r, f)
        return r, u, f

    def rays(self, width: int, height: int):
        """Ray origins and unit directions for every pixel centre, row-major from the top-left."""
        r, u, f = self.basis()
        t = np.tan(np.radians(self.fov) / 2)
        aspect = width / height
        xs = ((np.arange(width) + 0.5) / width * 2 - 1) * t * aspect
        ys = (1 - (np.arange(height) + 0.5) / height * 2) * t
        # single precision: what Embree takes, and half the memory traffic of a pixel grid
        gx, gy = np.meshgrid(xs.astype(np.float32), ys.astype(np.float32))
        d = gx[..., None] * r.astype(np.float32) + gy[..., None] * u.astype(np.float32) + f.astype(np.float32)
        d = d.reshape(-1, 3)
        d /= np.sqrt(np.einsum("ij,ij->i", d, d))[:, None]
        o = np.broadcast_to(self.eye, d.shape)
        return np.ascontiguousarray(o), d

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
    lo, hi = v.min(0), v.max(0)
    c = (lo + hi) / 2 if target is None else np.asarray(target, float)
    up = np.asarray(up, float)
    fwd = np.asarray(forward, float)
    side = np.cross(up, fwd)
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
    from prototype.muscles import vertex_normals

    return vertex_normals(v, f), np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])


def _interp(b, values, tri_vertices):
    """Barycentric interpolation of per-vertex ``values`` (V, C) at hits in triangles given by
    their corner indices (K, 3), single precision."""
    a = np.asarray(values, np.float32)
    return (b[:, :1] * a[tri_vertices[:, 0]] + b[:, 1:2] * a[tri_vertices[:, 1]]
            + b[:, 2:3] * a[tri_vertices[:, 2]])


def _sample_texture(tex, uv):
    import cv2

    tex = np.asarray(tex, np.float32)
    h, w = tex.shape[:2]
    n = len(uv)
    # cv2.remap limits map sides to 32767: lay the samples out as rows of 1024
    cols = 1024
    pad = (-n) % cols
    mx = np.pad(uv[:, 0] * w - 0.5, (0, pad)).astype(np.float32).reshape(-1, cols)
    my = np.pad((1 - uv[:, 1]) * h - 0.5, (0, pad)).astype(np.float32).reshape(-1, cols)
    out = cv2.remap(tex, mx, my, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    out = out.reshape(-1, tex.shape[2] if tex.ndim == 3 else 1)[:n]
    return np.repeat(out, 3, axis=1) if out.shape[1] == 1 else out[:, :3]


def prepare(meshes):
    """Merge meshes and build their Embree scene once, for several :func:`render` calls of the
    same geometry (views from different sides)."""
    from adapt.rays import RayScene

    meshes = [m for m in meshes if len(m["faces"])]
    v, f, offsets = _merge(meshes)
    return {"meshes": meshes, "v": v, "f": f, "offsets": offsets, "scene": RayScene(v, f)}


def raycast(meshes, camera: Camera, width: int, height: int, prepared=None):
    """Cast one ray per pixel; returns (mesh index, face index within mesh, barycentric, hit mask)."""
    pre = prepare(meshes) if prepared is None else prepared
    v, f, offsets = pre["v"], pre["f"], pre["offsets"]
    o, d = camera.rays(width, height)
    face, _, bary = pre["scene"].first(o, d)
    hit = face >= 0
    which = np.searchsorted(offsets, np.where(hit, face, 0), side="right") - 1
    return v, f, offsets, face, which, bary, hit, d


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
    import cv2

    w, h = size
    meshes = [m for m in meshes if len(m["faces"])] if prepared is None else prepared["meshes"]
    if camera is None:
        camera = orbit_camera(np.concatenate([np.asarray(m["vertices"]) for m in meshes]), view, pitch, fov)
    W, H = w * supersample, h * supersample
    v, f, offsets, face, which, bary, hit, d = raycast(meshes, camera, W, H, prepared)
    img = np.empty((W * H, 3))
    img[:] = background
    # light in camera space (right, up, towards viewer) -> world
    r, u, fwd = camera.basis()
    L = light[0] * r + light[1] * u - light[2] * fwd
    L /= np.linalg.norm(L)
    fill = -0.6 * r + 0.2 * u - 0.5 * fwd
    fill /= np.linalg.norm(fill)
    idx = np.flatnonzero(hit)
    if len(idx):
        fi = face[idx]
        wi = which[idx]
        b = bary[idx]
        if prepared is not None and "normals" in prepared:
            vn, fn = prepared["normals"]
        else:
            vn, fn = _vertex_normals(v, f)
            if prepared is not None:
                prepared["normals"] = (vn, fn)
        flat = np.array([bool(m.get("flat", False)) for m in meshes])[wi]
        b = b.astype(np.float32)
        n = _interp(b, vn, f[fi])
        n[flat] = fn[fi[flat]]
        n /= np.maximum(np.sqrt(np.einsum("ij,ij->i", n, n)), 1e-12)[:, None]
        back = np.einsum("ki,ki->k", n, d[idx]) > 0
        n[back] *= -1
        col = np.empty((len(idx), 3))
        for k, m in enumerate(meshes):
            sel = wi == k
            if not sel.any():
                continue
            lf = fi[sel] - offsets[k]
            mf = np.asarray(m["faces"], np.int64)[lf]
            if m.get("texture") is not None and m.get("uv") is not None:
                col[sel] = _sample_texture(m["texture"], _interp(b[sel], np.asarray(m["uv"], float), mf))
            elif m.get("colors") is not None:
                col[sel] = _interp(b[sel], np.asarray(m["colors"], float), mf)
            else:
                col[sel] = m.get("color", (0.78, 0.62, 0.54))
        diff = np.clip(n @ L, 0, None)
        dfill = np.clip(n @ fill, 0, None)
        hvec = L.astype(np.float32) - d[idx]
        hvec /= np.sqrt(np.einsum("ij,ij->i", hvec, hvec))[:, None]
        spec = np.clip(np.einsum("ki,ki->k", n, hvec), 0, None)
        for _ in range(3):  # ** 8 by squaring, then ** 5: ** 40 without the slow general power
            spec *= spec
        spec = spec * spec * spec * spec * spec
        ks = np.array([m.get("specular", specular) for m in meshes])[wi]
        shade = 0.22 + 0.78 * diff + 0.25 * dfill
        c = col * shade[:, None] + (ks * spec)[:, None]
        c[back] *= 0.35  # inside surfaces (mouth, eye sockets) read as shadowed
        img[idx] = c
    img = np.clip(img.reshape(H, W, 3), 0, 1)
    if supersample > 1:
        img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
    out = (img * 255 + 0.5).astype(np.uint8)
    return (out, camera) if return_camera else out


def contact_sheet(images, labels=None, cols: int = 4, pad: int = 6, background=255):
    """Tile equally sized uint8 images into one sheet with a label under each."""
    import cv2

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
    import cv2

    from adapt.atomic import write_bytes

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(np.asarray(image)[..., ::-1]))
    if not ok:  # pragma: no cover
        raise RuntimeError(f"could not encode PNG for {path}")
    write_bytes(path, buf.tobytes())
