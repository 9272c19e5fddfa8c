"""The glb's own ARKit morph targets against ICT-FaceKit's same-named shapes, region by region (issue 18).

What a morph-only client plays is scored, not the rig: each adapted head is written with
:func:`adapt.export.gltf.write_glb` and its targets are read back from the file
(:mod:`adapt.export.glb_read`; the skin mesh ``skin``, names in ``extras.targetNames``, metres →
mm). Heads as in ``bench_ict_expressions.py`` (its ``adapted_head``, ``closest_on_mesh``): ICT
identities scanned by the simulator and adapted with every clicked landmark. ICT's field is
sampled at the closest point of the ICT surface to each adapted-head vertex; vertices further
than ``--max-dist`` (3 mm) from it are left out of the comparison (not out of the leak).

**Names.** ARKit's ``…Left``/``…Right`` are the subject's sides (+x in the head frame). ICT names
its shapes ``…_L``/``…_R``; which side its ``_L`` moves is measured on the geometry (the
motion-weighted mean x of each ``_L`` shape, printed and written to the results) and the
mapping follows it. An ARKit name ICT has as such (``jawOpen``, ``mouthLeft``) maps to it;
an unsided ARKit name whose ICT shape is split (``browInnerUp``, ``cheekPuff``) maps to the
sum of ICT's ``_L`` and ``_R``; anything else is "no ICT shape".

**Regions** (adapted head, head frame, mm; ``_L``/``_R`` = the subject's left/right, side by
the sign of x; each vertex in the first region of this list that claims it; the skin's
``interior`` mask — inner lips, lid rims, nostrils — only in the mask regions):

- ``mouth_corner``: within 8 mm of the mouth corner (iBUG 55 L, 49 R);
- ``upper_lip``, ``lower_lip``: the masks of the same names;
- ``upper_lid``, ``lower_lid``: the masks ``upper_eyelid_*``, ``lower_eyelid_*``;
- ``brow``: within 10 mm of the brow polyline (iBUG 23–27 L, 18–22 R);
- ``nose``: within 8 mm of the wing (``alare_*``) or within 12 mm of the tip (``pronasale``), that side;
- ``cheek``: inside the xy polygon inner eye corner − 10 mm down, outer eye corner 6 mm down
  and 5 mm out, (outer eye corner x, mouth corner y), mouth corner 6 mm out, wing 4 mm out;
  front-facing (rest normal z > 0.2);
- ``chin``: |x| ≤ the mouth's half width, from 3 mm below the lower lip (iBUG 58) to 4 mm
  above the chin's lowest point (iBUG 09), front-facing;
- ``jaw``: within 12 mm of the jaw line (iBUG 4–14), or under the chin: below iBUG 09 + 4 mm,
  down to 45 mm below it, |x| ≤ mouth half width + 15, less than 55 mm behind iBUG 09;
- ``forehead``: from 5 mm above the brows' highest point to the hairline, |x| ≤ the outer
  eye corners', front-facing.

**Scores** per ARKit shape × region (targets of issue 18): ``ict_mm``/``ours_mm`` the mean
displacement length there; the region *counts* for the shape where ``ict_mm`` ≥ 1 mm or ≥ 25 %
of the shape's largest region ``ict_mm``; ``cos`` the cosine of the two region-mean
displacement vectors, ``ratio`` = ours_mm / ict_mm, ``err_mm`` the length of their
difference; a counting region passes when cos ≥ 0.8 and 0.6 ≤ ratio ≤ 1.6. ``leak_mm``: the
largest displacement of ours on any vertex of a region that does not count (target ≤ 1 mm).
Over several heads: ``ict_mm``, ``ours_mm``, ``cos`` are means over heads, ``ratio`` is the
ratio of the means, ``leak_mm`` the largest.

**Folds and contacts**, every ARKit target at 0.5 and 1, ``jawOpen`` at 1 with each
``mouth*`` target at 1 (speech) and ``mouthRollLower`` + ``mouthRollUpper``: ``flips``, the skin
triangles whose unit normal has a negative dot with its rest normal
(:func:`headfit.triangles.unit_face_normals`); ``lip_x`` lower-lip vertices within 8 mm of the
midline higher than the nearest (in x, z) upper-lip vertex by more than at rest (the lips
crossing), ``lip_mm`` the deepest; ``lid_in_eye`` lid-mask vertices behind the eyeball's
surface (closest point on the posed eye mesh, by its face normal, deeper than 0.1 mm),
``lid_mm`` the deepest.

**Sheets** (``--sheets DIR``, outside the repository): each head's 52 targets at weight 1,
rendered from the glb alone (skin = rest + delta; ``teeth_lower``, ``mouth_socket``, ``eye_L``,
``eye_R`` with their own same-named targets; rest positions from
:func:`adapt.export.animate.head_from_glb`), 8 columns. ``--realscans`` adds two real scans
(``leeperrysmith``, ``demoface``) made as ``bench_realscans.py`` makes them (independent
scanner, the six clicks), scored for folds and drawn; there is no ICT truth for them.

Usage::

    python benchmarks/bench_arkit_shapes.py [--identities 2] [--max-dist 3]
        [--sheets DIR] [--realscans]

Writes ``benchmarks/results/arkit_shapes.md``.
"""

from __future__ import annotations

import argparse
import datetime
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import bench_ict_expressions as E  # noqa: E402  (adapted_head, closest_on_mesh)
import common as C  # noqa: E402

COS_MIN, RATIO_RANGE, LEAK_MAX = 0.8, (0.6, 1.6), 1.0
COUNT_MM, COUNT_SHARE = 1.0, 0.25
PART_MESHES = ("teeth_lower", "mouth_socket", "eye_L", "eye_R")
REAL_SCANS = ("leeperrysmith", "demoface")
SIDED = ("mouth_corner", "upper_lid", "lower_lid", "brow", "nose", "cheek")
#: the regions' colours on the sheets' last tile, in REGION_ORDER's order
REGION_COLORS = [(0.9, 0.1, 0.1), (0.1, 0.3, 0.9), (0.95, 0.6, 0.1), (0.2, 0.7, 0.2), (0.7, 0.2, 0.8),
                 (0.1, 0.8, 0.8), (0.9, 0.9, 0.1), (0.5, 0.3, 0.1), (1.0, 0.5, 0.7), (0.0, 0.45, 0.3),
                 (0.6, 0.9, 0.4), (0.2, 0.2, 0.6), (0.9, 0.4, 0.4), (0.4, 0.6, 0.9), (0.5, 0.9, 0.9),
                 (0.95, 0.8, 0.5), (0.4, 0.1, 0.4)]
REGION_ORDER = ([f"mouth_corner_{s}" for s in "LR"] + ["upper_lip", "lower_lip"]
                + [f"{r}_{s}" for r in ("upper_lid", "lower_lid", "brow", "nose", "cheek") for s in "LR"]
                + ["chin", "jaw", "forehead"])


# --------------------------------------------------------------------------- the glb's targets

def glb_meshes(path) -> dict:
    """Mesh name → ``(rest mm, faces, {target name: delta mm})`` of a written glb (targets as
    stored: sparse accessors decoded; rest positions in the mesh's own node frame)."""
    from adapt.export.glb import MM_TO_M
    from adapt.export.glb_read import read_accessor, read_glb

    g, b = read_glb(path)
    out = {}
    for m in g["meshes"]:
        p = m["primitives"][0]
        rest = read_accessor(g, b, p["attributes"]["POSITION"]).astype(float) / MM_TO_M
        faces = read_accessor(g, b, p["indices"]).astype(np.int64).reshape(-1, 3)
        names = (m.get("extras") or {}).get("targetNames", [])
        deltas = {n: read_accessor(g, b, t["POSITION"]).astype(float) / MM_TO_M
                  for n, t in zip(names, p.get("targets", []))}
        out[m["name"]] = (rest, faces, deltas)
    return out


# --------------------------------------------------------------------------- ICT's names

def ict_sides(ict) -> dict:
    """Per ICT ``_L``/``_R`` pair, the motion-weighted mean x (mm, ICT frame: +x = the
    subject's left) of each shape, measured on the neutral head."""
    rows = {}
    for n in sorted(ict.expressions):
        if not n.endswith("_L") or n[:-2] + "_R" not in ict.expressions:
            continue
        xs = []
        for side in "LR":
            w = np.linalg.norm(ict.expressions[n[:-2] + "_" + side], axis=1)
            xs.append(float((w * ict.neutral[:, 0]).sum() / max(w.sum(), 1e-12)))
        rows[n[:-2]] = xs
    return rows


def ict_names(arkit: str, available, l_is_left: bool) -> list | None:
    """ICT shapes whose sum is ARKit's ``arkit`` (module doc), or ``None``."""
    if arkit in available:
        return [arkit]
    for word, side in (("Left", "L"), ("Right", "R")):
        if arkit.endswith(word):
            if not l_is_left:
                side = "R" if side == "L" else "L"
            n = f"{arkit[:-len(word)]}_{side}"
            return [n] if n in available else None
    pair = [f"{arkit}_L", f"{arkit}_R"]
    return pair if all(n in available for n in pair) else None


# --------------------------------------------------------------------------- regions

def polyline_distance(points, line) -> np.ndarray:
    """Distance of each point to the polyline through ``line``'s points."""
    p = np.asarray(points, float)
    best = np.full(len(p), np.inf)
    for a, b in zip(line[:-1], line[1:]):
        ab = b - a
        t = np.clip((p - a) @ ab / max(ab @ ab, 1e-12), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(p - (a + t[:, None] * ab), axis=1))
    return best


def inside_polygon(xy, poly) -> np.ndarray:
    """Even-odd test of 2D points against a closed polygon."""
    x, y = np.asarray(xy, float).T
    inside = np.zeros(len(x), bool)
    for (x0, y0), (x1, y1) in zip(poly, np.roll(poly, -1, axis=0)):
        crosses = (y0 > y) != (y1 > y)
        xc = x0 + (y - y0) * (x1 - x0) / np.where(y1 != y0, y1 - y0, 1.0)
        inside ^= crosses & (x < xc)
    return inside


def regions(head) -> dict:
    """Region name → (N,) bool over the skin's vertices (module doc), disjoint."""
    from headfit.triangles import vertex_normals

    v = np.asarray(head.vertices, float)
    lm = {k: np.asarray(p, float) for k, p in head.landmarks.items()}
    ib = lambda *ids: np.array([lm[f"ibug{i:02d}"] for i in ids])  # noqa: E731
    masks = head.masks
    interior = masks.get("interior", np.zeros(len(v), bool))
    front = vertex_normals(v, head.faces)[:, 2] > 0.2
    half_mouth = abs(lm["ibug55"][0] - lm["ibug49"][0]) / 2
    cand = {}
    for s, sign, corner, brow, eye_in, eye_out in (("L", 1, 55, (23, 24, 25, 26, 27), 43, 46),
                                                   ("R", -1, 49, (18, 19, 20, 21, 22), 40, 37)):
        side = sign * v[:, 0] > 0
        c, ei, eo, wing = lm[f"ibug{corner}"], lm[f"ibug{eye_in}"], lm[f"ibug{eye_out}"], lm[f"alare_{s}"]
        cand[f"mouth_corner_{s}"] = np.linalg.norm(v - c, axis=1) <= 8.0
        cand[f"upper_lid_{s}"] = masks[f"upper_eyelid_{s}"]
        cand[f"lower_lid_{s}"] = masks[f"lower_eyelid_{s}"]
        cand[f"brow_{s}"] = (polyline_distance(v, ib(*brow)) <= 10.0) & ~interior
        cand[f"nose_{s}"] = side & ~interior & ((np.linalg.norm(v - wing, axis=1) <= 8.0)
                                                | (np.linalg.norm(v - lm["pronasale"], axis=1) <= 12.0))
        poly = np.array([[ei[0], ei[1] - 10], [eo[0] + 5 * sign, eo[1] - 6], [eo[0], c[1]],
                         [c[0] + 6 * sign, c[1]], [wing[0] + 4 * sign, wing[1]]])
        cand[f"cheek_{s}"] = side & front & ~interior & inside_polygon(v[:, :2], poly)
    cand["upper_lip"], cand["lower_lip"] = masks["upper_lip"], masks["lower_lip"]
    chin_low, lip_low = lm["ibug09"], lm["ibug58"]
    cand["chin"] = (front & ~interior & (np.abs(v[:, 0]) <= half_mouth)
                    & (v[:, 1] <= lip_low[1] - 3.0) & (v[:, 1] >= chin_low[1] + 4.0))
    under = ((v[:, 1] < chin_low[1] + 4.0) & (v[:, 1] > chin_low[1] - 45.0)
             & (np.abs(v[:, 0]) <= half_mouth + 15.0) & (v[:, 2] > chin_low[2] - 55.0))
    cand["jaw"] = ~interior & ((polyline_distance(v, ib(*range(4, 15))) <= 12.0) | under)
    brow_top = ib(*range(18, 28))[:, 1].max()
    cand["forehead"] = (front & ~interior & (v[:, 1] >= brow_top + 5.0) & (v[:, 1] <= lm["hairline"][1])
                        & (np.abs(v[:, 0]) <= max(abs(lm["ibug37"][0]), abs(lm["ibug46"][0]))))
    taken = np.zeros(len(v), bool)
    out = {}
    for name in REGION_ORDER:
        out[name] = cand[name] & ~taken
        taken |= out[name]
    return out


# --------------------------------------------------------------------------- scoring

def ict_sampler(head, case, mesh_to_scan, max_dist):
    """``(keep, sample)``: the head vertices near the ICT surface and a function turning an ICT
    per-vertex field (ICT frame) into the head frame at those vertices' closest points."""
    m = np.linalg.inv(np.asarray(mesh_to_scan, float)) @ np.linalg.inv(np.asarray(head.scan_to_head, float))
    d, tri, bary = E.closest_on_mesh(C.apply(m, head.vertices), case.vertices, case.faces)
    keep = d <= max_dist
    back = np.linalg.inv(m[:3, :3])
    corners = case.faces[tri[keep]]

    def sample(field):
        return np.einsum("kj,kji->ki", bary[keep], field[corners]) @ back.T
    return keep, sample


def region_scores(ours, theirs, regs, keep) -> dict:
    """Region → ``{ict_mm, ours_mm, cos, err_mm, ours_max}`` of one shape on one head
    (``ours``: all skin vertices; ``theirs``: the kept vertices only)."""
    full = np.zeros_like(ours)
    full[keep] = theirs
    out = {}
    for name, r in regs.items():
        k = r & keep
        a, b = ours[k], full[k]
        ma, mb = a.mean(0) if len(a) else np.zeros(3), b.mean(0) if len(b) else np.zeros(3)
        den = np.linalg.norm(ma) * np.linalg.norm(mb)
        out[name] = {"ict_mm": float(np.linalg.norm(b, axis=1).mean()) if len(b) else 0.0,
                     "ours_mm": float(np.linalg.norm(a, axis=1).mean()) if len(a) else 0.0,
                     "cos": float(ma @ mb / den) if den > 0 else 0.0,
                     "err_mm": float(np.linalg.norm(ma - mb)),
                     "ours_max": float(np.linalg.norm(ours[r], axis=1).max(initial=0.0))}
    return out


def combine(per_head: list) -> dict:
    """Region scores over heads (module doc): means, ratio of means, leak inputs as maxima."""
    out = {}
    for name in per_head[0]:
        rs = [h[name] for h in per_head]
        row = {k: float(np.mean([r[k] for r in rs])) for k in ("ict_mm", "ours_mm", "cos", "err_mm")}
        row["ratio"] = row["ours_mm"] / row["ict_mm"] if row["ict_mm"] > 0 else float("inf")
        row["ours_max"] = max(r["ours_max"] for r in rs)
        out[name] = row
    top = max(r["ict_mm"] for r in out.values())
    for r in out.values():
        r["counts"] = r["ict_mm"] >= COUNT_MM or r["ict_mm"] >= COUNT_SHARE * top
        r["pass"] = r["counts"] and r["cos"] >= COS_MIN and RATIO_RANGE[0] <= r["ratio"] <= RATIO_RANGE[1]
    return out


def score_head(glb, head, case, m2s, ict, mapping, max_dist) -> dict:
    """ARKit name → region scores on one head (shapes ICT lacks left out)."""
    regs = regions(head)
    keep, sample = ict_sampler(head, case, m2s, max_dist)
    deltas = glb["skin"][2]
    out = {}
    for name, ict_list in mapping.items():
        if ict_list is None or name not in deltas:
            continue
        out[name] = region_scores(deltas[name], sample(ict.au_shape(ict_list)), regs, keep)
    return out


# --------------------------------------------------------------------------- folds and contacts

class PoseChecker:
    """Flips, lip crossings and lids inside the eyeballs of poses of one head's glb."""

    def __init__(self, glb, masks, parts):
        from headfit.triangles import unit_face_normals

        self.rest, self.faces, self.deltas = glb["skin"]
        self.n0 = unit_face_normals(self.rest, self.faces)
        v, m = self.rest, masks
        self.lower = np.flatnonzero(m["lower_lip"] & (np.abs(v[:, 0]) <= 8.0))
        self.upper = np.flatnonzero(m["upper_lip"] & (np.abs(v[:, 0]) <= 12.0))
        self.lids = {s: np.flatnonzero(m[f"upper_eyelid_{s}"] | m[f"lower_eyelid_{s}"]) for s in "LR"}
        self.eyes = {}
        for s in "LR":
            name = f"eye_{s}"
            if name in glb and name in parts:
                self.eyes[s] = (np.asarray(parts[name].vertices, float), glb[name][1], glb[name][2])
        self.lip_rest = self._lip_gap(self.rest)
        self.lid_rest = {s: self._lid_depth(self.rest, s, {}) for s in self.eyes}

    def _lip_gap(self, v):
        """Per midline lower-lip vertex: its height above the nearest (x, z) upper-lip vertex."""
        lo, up = v[self.lower], v[self.upper]
        d = ((lo[:, None, [0, 2]] - up[None, :, [0, 2]]) ** 2).sum(-1)
        return lo[:, 1] - up[d.argmin(1), 1]

    def _lid_depth(self, v, side, weights):
        """Per lid vertex: how deep (mm, > 0 = inside) it lies behind the posed eye's surface."""
        import trimesh

        ev, ef, ed = self.eyes[side]
        ev = ev + sum((w * ed[n] for n, w in weights.items() if n in ed), np.zeros_like(ev))
        mesh = trimesh.Trimesh(ev, ef, process=False)
        p = v[self.lids[side]]
        cp, _, tri = trimesh.proximity.closest_point(mesh, p)
        return -np.einsum("ij,ij->i", p - cp, mesh.face_normals[tri])

    def check(self, weights: dict) -> dict:
        from headfit.triangles import unit_face_normals

        v = self.rest + sum((w * self.deltas[n] for n, w in weights.items()), np.zeros_like(self.rest))
        flips = int((np.einsum("ij,ij->i", unit_face_normals(v, self.faces), self.n0) < 0).sum())
        rise = self._lip_gap(v) - np.maximum(self.lip_rest, 0.0)
        row = {"flips": flips, "lip_x": int((rise > 0.05).sum()), "lip_mm": float(max(rise.max(initial=0), 0))}
        depth = [self._lid_depth(v, s, weights) - np.maximum(self.lid_rest[s], 0.0) for s in self.eyes]
        depth = np.concatenate(depth) if depth else np.zeros(0)
        row["lid_in_eye"] = int((depth > 0.1).sum())
        row["lid_mm"] = float(max(depth.max(initial=0), 0))
        return row


def pose_table(checkers: dict, names) -> tuple[dict, list]:
    """Per ARKit name ``{w: worst check over heads}`` at 0.5 and 1, and the combinations' rows."""
    worst = lambda rows: {k: max(r[k] for r in rows) for k in rows[0]}  # noqa: E731
    single = {}
    for n in names:
        single[n] = {w: worst([c.check({n: w}) for c in checkers.values()]) for w in (0.5, 1.0)}
    combos = [{"jawOpen": 1.0, n: 1.0} for n in names if n.startswith("mouth")]
    combos.append({"mouthRollLower": 1.0, "mouthRollUpper": 1.0})
    rows = []
    for wts in combos:
        row = {"pose": " + ".join(wts)}
        for head, c in checkers.items():
            r = c.check(wts)
            row[f"{head} flips"] = r["flips"]
            row[f"{head} lip_x"] = f"{r['lip_x']} ({r['lip_mm']:.1f})"
            row[f"{head} lid"] = r["lid_in_eye"]
        rows.append(row)
    return single, rows


# --------------------------------------------------------------------------- contact sheets

def render_sheet(glb, glb_head, names, out_png, title, size=(240, 240)) -> Path:
    """The 52 targets at weight 1 from the glb alone, labelled, 8 columns, one PNG."""
    from prototype.render import contact_sheet, orbit_camera, render, save_png

    rest, faces, deltas = glb["skin"]
    lm = glb_head.landmarks
    face = (rest[:, 1] > lm["ibug09"][1] - 30) & (rest[:, 1] < lm["hairline"][1] + 10) & (rest[:, 2] > -30)
    cam = orbit_camera(rest[face], "front", 0.0, 18.0)

    def meshes(name):
        skin = {"vertices": rest + deltas.get(name, 0.0), "faces": faces}
        if glb_head.uv is not None and glb_head.texture is not None:
            skin.update(uv=glb_head.uv, texture=glb_head.texture)
        else:
            skin["color"] = (0.85, 0.7, 0.6)
        out = [skin]
        for pname, p in glb_head.parts.items():
            pv = np.asarray(p.vertices, float)
            if pname in PART_MESHES and pname in glb:
                pv = pv + glb[pname][2].get(name, 0.0)
            m = {"vertices": pv, "faces": p.faces}
            if p.uv is not None and getattr(p, "texture", None) is not None:
                m.update(uv=p.uv, texture=p.texture)
            else:
                m["color"] = p.color or (0.9, 0.9, 0.9)
            out.append(m)
        return out

    images = [render(meshes(n), size=size, camera=cam, supersample=1) for n in ["(rest)"] + list(names)]
    regs = regions(glb_head)
    colors = np.full((len(rest), 3), 0.75)
    for k, name in enumerate(REGION_ORDER):  # the regions, each its own colour, on the rest head
        colors[regs[name]] = REGION_COLORS[k % len(REGION_COLORS)]
    images.append(render([{"vertices": rest, "faces": faces, "colors": colors}], size=size, camera=cam,
                         supersample=1))
    sheet = contact_sheet(images, ["rest"] + list(names) + ["regions"], cols=8)
    import cv2  # lazy: only the sheets need it

    band = np.full((26, sheet.shape[1], 3), 255, np.uint8)
    cv2.putText(band, title, (8, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (160, 0, 0), 1, cv2.LINE_AA)
    save_png(out_png, np.vstack([band, sheet]))
    return Path(out_png)


# --------------------------------------------------------------------------- heads

def with_glb(head, path: Path, **extra) -> dict:
    """Write ``head``'s glb and read it back: its meshes' targets and the Head it holds."""
    from adapt.export.animate import head_from_glb
    from adapt.export.gltf import write_glb

    write_glb(head, path)
    return {"head": head, "glb": glb_meshes(path), "glb_head": head_from_glb(path), "path": path, **extra}


def ict_heads(ict, n: int, work: Path) -> dict:
    out = {}
    for s in range(n):
        head, case, m2s = E.adapted_head(ict, s, work)
        out[case.name] = with_glb(head, work / f"{case.name}.glb", case=case, m2s=m2s)
        print(f"{case.name}: adapted, glb written; masks {sorted(head.masks)}; named landmarks "
              f"{sorted(k for k in head.landmarks if not k.startswith('ibug'))}", flush=True)
    return out


def real_heads(data: Path, work: Path) -> dict:
    """The real scans as ``bench_realscans.py`` makes them (independent scanner, six clicks)."""
    import bench_realscans as BR
    import prototype
    import realscans as R
    from adapt.pipeline import adapt_target
    from adapt.scan.folder import load_scan
    from adapt.scan.meshing import build_target

    proto = prototype.load_default()
    out = {}
    for name in REAL_SCANS:
        folder = work / f"{name}_independent"
        BR.make_independent(R.load(name, data), folder)
        files = BR.click_files(folder)
        target = build_target(load_scan(folder))
        head = adapt_target(target, BR.points_for(folder, target, "six", files, []), proto)
        out[name] = with_glb(head, work / f"{name}.glb")
        print(f"{name}: adapted (six clicks), glb written", flush=True)
    return out


# --------------------------------------------------------------------------- tables

def summary_rows(scores: dict, mapping: dict, single: dict) -> list:
    """One row per ARKit shape (module doc)."""
    rows = []
    for name, ict_list in mapping.items():
        f = single.get(name, {0.5: {}, 1.0: {}})
        row = {"shape": name, "ICT": "+".join(ict_list) if ict_list else "no ICT shape"}
        sc = scores.get(name)
        if sc:
            cnt = [r for r in sc.values() if r["counts"]]
            rest = [(k, r["ours_max"]) for k, r in sc.items() if not r["counts"]]
            where, leak = max(rest, key=lambda t: t[1]) if rest else ("-", 0.0)
            where = where if leak >= 0.05 else "-"
            ratios = [r["ratio"] for r in cnt]
            row.update(counts=len(cnt), passed=sum(r["pass"] for r in cnt),
                       worst_cos=min((r["cos"] for r in cnt), default=float("nan")),
                       worst_ratio=max(ratios, key=lambda x: abs(np.log(max(x, 1e-6)))) if ratios else float("nan"),
                       leak_mm=leak, leak_in=where)
        row.update({"flips 0.5": f[0.5].get("flips", ""), "flips 1": f[1.0].get("flips", ""),
                    "lip_x 1": f[1.0].get("lip_x", ""), "lid 0.5/1": f"{f[0.5].get('lid_in_eye', '')}/"
                    f"{f[1.0].get('lid_in_eye', '')}"})
        rows.append(row)
    return rows


def long_rows(scores: dict) -> list:
    """Shape × region: every counting region, and every other region where ours moves > 1 mm."""
    rows = []
    for name, sc in scores.items():
        for reg, r in sc.items():
            if not r["counts"] and r["ours_max"] <= LEAK_MAX:
                continue
            rows.append({"shape": name, "region": reg, "counts": "yes" if r["counts"] else "no",
                         "ict_mm": r["ict_mm"], "ours_mm": r["ours_mm"], "cos": r["cos"],
                         "ratio": r["ratio"], "err_mm": r["err_mm"], "ours_max": r["ours_max"],
                         "result": ("pass" if r["pass"] else "FAIL") if r["counts"] else
                         ("leak" if r["ours_max"] > LEAK_MAX else "")})
    return rows


def failures(scores: dict, single: dict, combos: list, mapping: dict) -> list:
    """'What fails and where', one line per shape, from the numbers alone."""
    lines = []
    for name, ict_list in mapping.items():
        bits = []
        sc = scores.get(name, {})
        for reg, r in sorted(sc.items(), key=lambda kv: -kv[1]["err_mm"]):
            if r["counts"] and not r["pass"]:
                why = []
                if r["cos"] < COS_MIN:
                    why.append(f"cos {r['cos']:.2f}")
                if not RATIO_RANGE[0] <= r["ratio"] <= RATIO_RANGE[1]:
                    why.append(f"{r['ratio']:.2f}× ICT")
                bits.append(f"{reg} ({', '.join(why)}: ours {r['ours_mm']:.1f} vs ICT {r['ict_mm']:.1f} mm)")
            elif not r["counts"] and r["ours_max"] > LEAK_MAX:
                bits.append(f"leaks {r['ours_max']:.1f} mm into {reg}")
        f = single.get(name, {})
        for w in (0.5, 1.0):
            c = f.get(w, {})
            if c.get("flips"):
                bits.append(f"{c['flips']} flipped triangles at {w:g}")
            if c.get("lip_x"):
                bits.append(f"lips cross at {w:g} ({c['lip_x']} vertices, {c['lip_mm']:.1f} mm)")
            if c.get("lid_in_eye"):
                bits.append(f"lid inside the eyeball at {w:g} ({c['lid_in_eye']} vertices, {c['lid_mm']:.1f} mm)")
        if ict_list is None:
            bits.insert(0, "not scored: no ICT shape")
        if bits:
            lines.append(f"- **{name}**: " + "; ".join(bits))
    for r in combos:
        bad = [f"{k} {v}" for k, v in r.items() if k != "pose" and v not in (0, "0 (0.0)")]
        if bad:
            lines.append(f"- **{r['pose']}**: " + ", ".join(bad))
    return lines


def tree_state() -> str:
    """The commit the package was at, and whether its working tree differed (the glb is what the
    tree wrote, other people's uncommitted edits included)."""
    import subprocess

    def git(*a):
        r = subprocess.run(["git", "-C", str(C.ROOT), *a], capture_output=True, text=True)
        return r.stdout.strip() if r.returncode == 0 else ""
    head = git("rev-parse", "--short", "HEAD") or "unknown"
    dirty = git("status", "--porcelain", "--", "adapt", "prototype", "headfit", "landmarks")
    n = len(dirty.splitlines())
    return f"commit {head}" + (f", {n} uncommitted package files" if n else ", clean package tree")


def report(args, sides, l_is_left, mapping, summary, longr, combos, fails, heads) -> str:
    now = datetime.datetime.now().strftime("%Y-%m-%d %H:%M")
    cmd = "python benchmarks/bench_arkit_shapes.py " + " ".join(args.argv)
    scored = [r for r in summary if "counts" in r]
    full = [r["shape"] for r in scored if r["passed"] == r["counts"]]
    clean = [r["shape"] for r in scored if r["passed"] == r["counts"] and r["leak_mm"] <= LEAK_MAX]
    worst = sorted((r for r in longr if r["result"] == "FAIL"), key=lambda r: -r["err_mm"])[:10]
    side_rows = [{"ICT pair": k, "x of _L": xl, "x of _R": xr} for k, (xl, xr) in sides.items()]
    lines = [f"# The glb's own ARKit targets against ICT-FaceKit — {now}", "",
             f"`{cmd.strip()}` ({tree_state()})", "",
             f"Heads scored against ICT: {', '.join(h for h in heads if heads[h].get('case'))} (ICT identities "
             "scanned by the simulator, adapted with every clicked landmark); folds and contacts also on: "
             f"{', '.join(heads)}. Targets read back from each head's written glb (the skin mesh's own "
             f"targets). Regions, scores and checks: the script's docstring. Vertices within {args.max_dist} mm "
             "of the ICT surface compared; region values are means over the ICT heads, folds and contacts the "
             "worst head.", "",
             "**Sides.** ICT's `_L` shapes move "
             + ("+x, the subject's **left**" if l_is_left else "−x, the subject's **right**")
             + f" (motion-weighted mean x, mm, on ICT's neutral head, in {sum((xl > xr) == l_is_left for xl, xr in sides.values())}"
             f" of {len(sides)} pairs), so `…Left` ↔ `…_{'L' if l_is_left else 'R'}`.", "",
             C.fmt_table(side_rows),
             f"**Summary**: {len(scored)} of 52 ARKit shapes have an ICT shape"
             + (f" (none: {', '.join(r['shape'] for r in summary if 'counts' not in r)})" if len(scored) < 52 else "")
             + f"; {len(full)} pass on every region that counts ({', '.join(full) or 'none'}); "
             f"{len(clean)} of them also leak ≤ {LEAK_MAX:g} mm ({', '.join(clean) or 'none'}). "
             f"Region × shape pairs that count: {sum(r['counts'] for r in scored)}, pass: "
             f"{sum(r['passed'] for r in scored)}. Shapes with flipped triangles at 1: "
             f"{sum(1 for r in summary if r['flips 1'])}, at 0.5: {sum(1 for r in summary if r['flips 0.5'])}.", "",
             "`counts` regions where ICT moves, `passed` of them with cos ≥ 0.8 and ratio 0.6–1.6, `worst_cos`, "
             "`worst_ratio` (furthest from 1), `leak_mm` ours' largest displacement in a region that does not "
             "count (`leak_in`), `flips` turned-over skin triangles at weight 0.5 / 1, `lip_x 1` lower-lip "
             "vertices above the upper lip at 1, `lid` lid vertices inside the eyeball at 0.5/1.", "",
             C.fmt_table(summary), "## The ten worst shape × region pairs (largest `err_mm` among the failing)", "",
             C.fmt_table(worst) if worst else "(none)\n",
             "## Speech combinations (each head: flips, lip crossings (deepest mm), lid vertices in the eyeball)", "",
             C.fmt_table(combos), "## What fails and where (generated)", "", *fails, "",
             "## Shape × region", "",
             "Every region that counts for the shape, and every other region where ours moves > 1 mm "
             "(`leak`). `err_mm` = |ours' region-mean vector − ICT's|; `ours_max` ours' largest displacement "
             "there.", "", C.fmt_table(longr)]
    return "\n".join(lines) + "\n"


def main(argv=None):
    from adapt.export.arkit import ARKIT_NAMES

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--identities", type=int, default=2)
    ap.add_argument("--max-dist", type=float, default=3.0,
                    help="compare head vertices within this distance (mm) of the ICT surface")
    ap.add_argument("--sheets", default=None, help="folder (outside the repository) for the contact sheets")
    ap.add_argument("--realscans", action="store_true", help="also the real scans leeperrysmith and demoface")
    ap.add_argument("--out", default=str(C.RESULTS / "arkit_shapes.md"))
    args = ap.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)
    if args.sheets and Path(args.sheets).resolve().is_relative_to(C.ROOT):
        raise SystemExit(f"{args.sheets}: the sheets go outside the repository (they carry the scans' textures)")
    data = C.require_shared()
    ict = C.load_ict(data)
    sides = ict_sides(ict)
    l_is_left = sum(xl > xr for xl, xr in sides.values()) * 2 > len(sides)
    for k, (xl, xr) in sides.items():
        print(f"ICT {k}: _L centred at x = {xl:+.1f} mm, _R at {xr:+.1f} mm", flush=True)
    mapping = {n: ict_names(n, ict.expressions, l_is_left) for n in ARKIT_NAMES}
    work = Path(tempfile.mkdtemp(prefix="bench_arkit_"))
    heads = ict_heads(ict, args.identities, work)
    per_head = [score_head(h["glb"], h["head"], h["case"], h["m2s"], ict, mapping, args.max_dist)
                for h in heads.values()]
    scores = {n: combine([p[n] for p in per_head]) for n in mapping if all(n in p for p in per_head)}
    if args.realscans:
        heads.update(real_heads(data, work))
    for name, h in heads.items():
        if not np.allclose(h["glb"]["skin"][0], h["head"].vertices, atol=1e-3):
            raise SystemExit(f"{name}: the glb's skin is not the head's vertex for vertex; masks would not apply")
    checkers = {name: PoseChecker(h["glb"], h["head"].masks, h["glb_head"].parts) for name, h in heads.items()}
    present = [n for n in ARKIT_NAMES if all(n in h["glb"]["skin"][2] for h in heads.values())]
    single, combos = pose_table(checkers, present)
    summary = summary_rows(scores, mapping, single)
    longr = long_rows(scores)
    text = report(args, sides, l_is_left, mapping, summary, longr, combos,
                  failures(scores, single, combos, mapping), heads)
    print(text)
    C.save_result(args.out, text)
    if args.sheets:
        Path(args.sheets).mkdir(parents=True, exist_ok=True)
        for name, h in heads.items():
            p = render_sheet(h["glb"], h["glb_head"], ARKIT_NAMES, Path(args.sheets) / f"arkit_{name}.png",
                             f"{name}: the glb's ARKit targets at weight 1")
            print(f"sheet: {p}", flush=True)
    return summary


if __name__ == "__main__":
    main()
