"""The ``Head``: an adapted (or the prototype's own) textured, rigged head, ready to export.

Everything downstream of adaptation (glTF, OBJ, previews, animation, the viewer, batch reports)
takes a ``Head``, so the exporters can be built and tested on ``Head.from_prototype`` alone.
"""

from __future__ import annotations

import pickle
from dataclasses import dataclass, field

import numpy as np

from headfit.memo import LRU, content_key

#: rigs bound to skins, by the content of the rig and of the skin: the bindings a head's
#: outputs (glTF, previews, rig.json) and the prototype's eyes share
_BINDINGS = LRU(4)


def _binding_key(rig, vertices, faces) -> str:
    """The content of a rig (its pickle: every muscle, the jaw, lids and eyes) and of a skin."""
    return content_key(np.asarray(vertices, float), np.asarray(faces, np.int64),
                       np.frombuffer(pickle.dumps(rig, protocol=pickle.HIGHEST_PROTOCOL), np.uint8))


def bind_rig(rig, vertices, faces):
    """``rig.bind(vertices, faces)``, cached by the content of the three."""
    return _BINDINGS.get(_binding_key(rig, vertices, faces), lambda: rig.bind(vertices, faces))


@dataclass
class Head:
    """An adapted head in the head frame (+y up, looking along +z, millimetres).

    Attributes
    ----------
    vertices, faces, uv : arrays
        Skin mesh in the prototype's topology and UV atlas (uv convention: ``v = 1 - y/H``).
    texture : (H, W, 3) float32 or None
        Skin texture in the atlas.
    parts : dict[str, prototype.model.Part]
        Eyes, teeth rows and mouth socket, already placed for this head.
    rig : prototype.rig.Rig or None
        The rig bound to these vertices (muscle points stored relative to the skin).
    landmarks : dict[str, (3,) array]
        Every prototype landmark evaluated on this skin, head frame.
    masks : dict[str, (N,) bool]
        The prototype's per-vertex masks.
    scan_to_head : (4, 4) array
        Maps scan coordinates (scan units) to the head frame (mm); identity for the prototype.
    units : str
        Units of the head frame (always ``"mm"``).
    report : dict
        What the adaptation did (timings, residuals, counts, warnings).
    name : str
    scan_uv : (N, 2) array or None
        Eq.-20 texture coordinates into the scan's reflectance (None for the prototype).
    scan_texture : image or None
        The scan's reflectance that ``scan_uv`` points into.
    fitted : (N,) bool or None
        Skin vertices constrained to the scan by local adaptation (None for the prototype).
    normal_map : (H, W, 3) uint8 or None
        The scan's relief as a tangent-space normal map in the atlas (:mod:`adapt.export.normalmap`).
    lod : adapt.fit.lod.SkinLod or None
        A finer skin for the exported meshes (``--lod 1|2``): its operator ``S`` carries UVs,
        jaw weights, masks and morph targets from this skin; None: these vertices are exported.
    binding : prototype.rig.BoundRig or None
        ``rig`` bound to ``vertices`` and ``faces``, when whoever made the head has it (the
        pipeline binds while refitting the eyes). Used only while it is the binding of this very
        rig, vertex and face array (a head made by ``dataclasses.replace`` with new vertices
        binds anew); a head's arrays are not edited in place.
    """

    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    texture: np.ndarray | None = None
    parts: dict = field(default_factory=dict)
    rig: object = None
    landmarks: dict = field(default_factory=dict)
    masks: dict = field(default_factory=dict)
    scan_to_head: np.ndarray = field(default_factory=lambda: np.eye(4))
    units: str = "mm"
    report: dict = field(default_factory=dict)
    name: str = "head"
    scan_uv: np.ndarray | None = None
    scan_texture: np.ndarray | None = None
    fitted: np.ndarray | None = None
    normal_map: np.ndarray | None = None
    lod: object = field(default=None, compare=False, repr=False)
    binding: object = field(default=None, compare=False, repr=False)

    @classmethod
    def from_prototype(cls, proto) -> "Head":
        """The prototype itself as a head (identity transform, its own texture)."""
        return cls(
            vertices=np.array(proto.vertices, float),
            faces=np.array(proto.faces, np.int64),
            uv=np.array(proto.uv, float),
            texture=proto.texture,
            parts=dict(proto.parts),
            rig=proto.rig,
            landmarks={k: np.asarray(v, float) for k, v in proto.landmarks().items()},
            masks=dict(proto.masks),
            name=proto.name,
        )

    def bound_rig(self):
        """The rig bound to this head's skin, or None: :attr:`binding` when it is this skin's,
        else :func:`bind_rig` (cached by content)."""
        if self.rig is None:
            return None
        b = self.binding
        if b is not None and b.rig is self.rig and b.rest is self.vertices and b.faces is self.faces:
            return b
        return bind_rig(self.rig, self.vertices, self.faces)

    def meshes_for_render(self, vertices=None, part_transforms=None):
        """List of mesh dicts for :func:`prototype.render.render` (skin + parts)."""
        v = self.vertices if vertices is None else vertices
        skin = {"vertices": v, "faces": self.faces}
        if self.texture is not None:
            skin.update(uv=self.uv, texture=self.texture)
        out = [skin]
        for name, p in self.parts.items():
            pv = p.posed(part_transforms or {})
            m = {"vertices": pv, "faces": p.faces, "color": p.color or (0.9, 0.9, 0.9)}
            tex = getattr(p, "texture", None)
            if tex is not None and p.uv is not None:
                m.update(uv=p.uv, texture=tex)
            out.append(m)
        return out
