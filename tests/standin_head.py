"""A small stand-in head for the exporter tests: an ellipsoid skin with a rig exposing the
``prototype.rig.BoundRig`` interface (Waters linear and sphincter muscles from
``prototype.muscles``, a jaw rotation, eyelid rotations and gaze), and eye/teeth parts.

Used when ``prototype.load_default()`` is not available, and to test the writer on a head
whose every control is known. Same frame as the prototype: mm, +y up, looking along +z.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


from prototype.model import Part  # noqa: E402


@dataclass
class FakeMuscle:
    name: str
    type: str
    params: dict

    def to_json(self):
        return {"name": self.name, "type": self.type, **self.params}


def _affine(r, t):
    a = np.eye(4)
    a[:3, :3] = r
    a[:3, 3] = t
    return a


class FakeRig:
    def __init__(self):
        self.muscles = [
            FakeMuscle("zygomatic_major_L", "linear", {"v1": [55, 0, 55], "v2": [28, -38, 70], "angle": 30}),
            FakeMuscle("zygomatic_major_R", "linear", {"v1": [-55, 0, 55], "v2": [-28, -38, 70], "angle": 30}),
            FakeMuscle("frontalis_inner_L", "linear", {"v1": [15, 85, 50], "v2": [15, 45, 72], "angle": 30}),
            FakeMuscle("frontalis_inner_R", "linear", {"v1": [-15, 85, 50], "v2": [-15, 45, 72], "angle": 30}),
            FakeMuscle("orbicularis_oris", "sphincter", {"centre": [0, -40, 75]}),
        ]

    @property
    def controls(self):
        return [m.name for m in self.muscles] + ["jaw_open", "blink_L", "blink_R", "gaze_yaw", "gaze_pitch"]

    def bind(self, v, f):
        return FakeBound(self, v, f)

    def to_json(self):
        return {"format": "fake-rig", "muscles": [m.to_json() for m in self.muscles]}


class FakeBound:
    def __init__(self, rig, v, f):
        from prototype import muscles as M

        self.rig, self.rest = rig, np.asarray(v, float)
        n = len(v)
        self.fields = {}
        for m in rig.muscles:
            d = np.zeros((n, 3))
            if m.type == "linear":
                v1, v2 = np.array(m.params["v1"], float), np.array(m.params["v2"], float)
                L = np.linalg.norm(v2 - v1)
                idx, disp = M.linear_field(self.rest, v1, v2, m.params["angle"], 1.0 * L, 1.4 * L, 0.2 * L)
            else:
                frame = np.eye(3)
                idx, disp = M.sphincter_field(self.rest, m.params["centre"], frame, 30, 18, 12, 0.5, 8, 30)
            d[idx] = disp
            self.fields[m.name] = d
        self.jaw_pivot = np.array([0.0, -5.0, 0.0])
        y = self.rest[:, 1]
        self.jaw_w = np.clip((-15.0 - y) / 25.0, 0, 1) * (self.rest[:, 2] > -20)
        self.eye_centres = {"L": np.array([32.0, 30.0, 62.0]), "R": np.array([-32.0, 30.0, 62.0])}
        self.lid = {s: (np.linalg.norm(self.rest - c, axis=1) < 24) & (self.rest[:, 1] > c[1] + 3)
                    for s, c in self.eye_centres.items()}

    def displacement(self, c):
        return self.fields[c] if c in self.fields else self.deform({c: 1.0}) - self.rest

    def deform(self, w):
        from prototype import muscles as M

        out = self.rest.copy()
        for c, a in w.items():
            if c in self.fields:
                out += a * self.fields[c]
        if w.get("jaw_open"):
            out = M.rotate_about_axis(out, self.jaw_pivot, np.array([1.0, 0, 0]),
                                      self.jaw_w * np.radians(20) * w["jaw_open"])
        for s in ("L", "R"):
            b = w.get(f"blink_{s}", 0.0)
            if b:
                i = self.lid[s]
                out[i] = M.rotate_about_axis(out[i], self.eye_centres[s], np.array([1.0, 0, 0]),
                                             np.full(i.sum(), np.radians(35) * b))
        return out

    def part_transforms(self, w):
        from prototype.muscles import rotation_matrix

        r = rotation_matrix(np.array([1.0, 0, 0]), np.radians(20) * w.get("jaw_open", 0.0))
        out = {"jaw": _affine(r, self.jaw_pivot - r @ self.jaw_pivot)}
        ry = rotation_matrix(np.array([0, 1.0, 0]), np.radians(30) * w.get("gaze_yaw", 0.0))
        rp = rotation_matrix(np.array([1.0, 0, 0]), -np.radians(25) * w.get("gaze_pitch", 0.0))
        for s, c in self.eye_centres.items():
            R = ry @ rp
            out[f"eye_{s}"] = _affine(R, c - R @ c)
        return out


def _sphere(subdiv, radius, centre):
    import trimesh

    s = trimesh.creation.icosphere(subdiv, radius=radius)
    return np.asarray(s.vertices) + centre, np.asarray(s.faces, np.int64)


def standin_head(subdiv: int = 4):
    """An ``adapt.head.Head`` with the fake rig (≈2.5k skin vertices at subdiv 4)."""
    from adapt.head import Head

    v, f = _sphere(subdiv, 1.0, 0)
    v = v * np.array([70.0, 95.0, 80.0])
    # spherical uv and a simple striped texture
    u = 0.5 + np.arctan2(v[:, 0], v[:, 2]) / (2 * np.pi)
    vv = 0.5 + np.arcsin(np.clip(v[:, 1] / 95.0, -1, 1)) / np.pi
    uv = np.column_stack([u, vv])
    tex = np.zeros((64, 64, 3), np.float32)
    tex[...] = (0.85, 0.65, 0.55)
    tex[::8] = (0.6, 0.4, 0.35)
    parts = {}
    for s, x in (("L", 32.0), ("R", -32.0)):
        ev, ef = _sphere(2, 11.0, np.array([x, 30.0, 62.0]))
        parts[f"eye_{s}"] = Part(f"eye_{s}", ev, ef, None, (0.95, 0.95, 0.95), f"eye_{s}")
    for name, y, att in (("teeth_upper", -33.0, "skull"), ("teeth_lower", -45.0, "jaw")):
        tv, tf = _sphere(1, 6.0, np.array([0.0, y, 68.0]))
        parts[name] = Part(name, tv * [1, 0.5, 1] + [0, y * 0.5, 0], tf, None, (0.95, 0.93, 0.85), att)
    return Head(vertices=v, faces=f, uv=uv, texture=tex, parts=parts, rig=FakeRig(), name="standin")


def rigged_face_head(subdiv: int = 4):
    """A Head on ``test_rig.synthetic_face`` with the *real* rig (``prototype.rig``) placed by
    ``rig_from_landmarks``, plus eyeballs at the rig's eye centres and two teeth rows."""
    from adapt.head import Head
    from prototype.rig_placement import rig_from_landmarks
    from test_rig import synthetic_face

    v, f, lm = synthetic_face(subdiv)
    rig = rig_from_landmarks(v, f, lm)
    bound = rig.bind(v, f)
    parts = {}
    for s, c in bound.eye_centres.items():
        ev, ef = _sphere(2, 10.0, np.asarray(c))
        parts[f"eye_{s}"] = Part(f"eye_{s}", ev, ef, None, (0.95, 0.95, 0.95), f"eye_{s}")
    mouth = 0.5 * (lm["ibug52"] + lm["ibug58"])
    for name, dy, att in (("teeth_upper", 3.0, "skull"), ("teeth_lower", -3.0, "jaw")):
        tv, tf = _sphere(1, 6.0, mouth + [0.0, dy, -12.0])
        parts[name] = Part(name, tv, tf, None, (0.95, 0.93, 0.85), att)
    u = 0.5 + np.arctan2(v[:, 0], v[:, 2]) / (2 * np.pi)
    uv = np.column_stack([u, (v[:, 1] - v[:, 1].min()) / np.ptp(v[:, 1])])
    tex = np.zeros((32, 32, 3), np.float32)
    tex[...] = (0.84, 0.66, 0.57)
    tex[:, ::4] = (0.7, 0.5, 0.45)
    h = Head(vertices=v, faces=f, uv=uv, texture=tex, parts=parts, rig=rig, landmarks=lm, name="rigged_face")
    object.__setattr__(h, "_bound", bound)
    return h
