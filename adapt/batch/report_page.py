"""``OUT_ROOT/report.html``: the batch report a person scans in a minute.

One self-contained page (inline CSS and JS, no network): one card per scan, worst first, with
the head's thumbnail (``<scan>/preview.png`` by relative link), status and error, QC flags, a
fit-error heat-map (one coloured cell per landmark: its residual in mm, green → red) and links
to the head's files.
"""

from __future__ import annotations

import html
import json
import sys
from pathlib import Path

from adapt.batch.qc import FLAG_TEXT, OK, QCThresholds, severity
from headfit.atomic import write_text

#: Files of an adapted head that the page links to, if present.
#: Per-landmark cells shown before "+N more" (iBUG-68 results would need 68).
MAX_CELLS = 16
HEAD_FILES = ["head.glb", "head.obj", "rig.json", "landmarks3d.json", "report.json", "preview.png"]

_CSS = """
body{font:14px/1.4 system-ui,sans-serif;margin:16px;background:#f6f6f4;color:#222}
h1{font-size:20px;margin:0 0 4px}
.counts span{display:inline-block;margin-right:12px}
.bar{margin:8px 0 14px}
.card{display:flex;gap:14px;background:#fff;border:1px solid #ddd;border-left:6px solid #3a3;
 border-radius:4px;padding:10px;margin:8px 0}
.card.failed,.card.crashed{border-left-color:#c22}.card.needs_landmarks{border-left-color:#e90}
.card.flagged{border-left-color:#e90}
.thumb{width:128px;height:128px;flex:none;background:#eee;display:flex;align-items:center;
 justify-content:flex-start;color:#999;font-size:12px;border-radius:3px;overflow:hidden}
.thumb img{max-width:128px;max-height:128px}
.heatsvg{flex:none}
.name{font-weight:600;font-size:16px}
.status{font-size:12px;padding:1px 6px;border-radius:8px;color:#fff;background:#3a3;margin-left:6px}
.failed .status,.crashed .status{background:#c22}.needs_landmarks .status{background:#e90}
.err{color:#a11;font-family:monospace;font-size:12px;word-break:break-all;margin:4px 0}
.flag{display:inline-block;background:#fde6c0;color:#7a4a00;border-radius:3px;padding:0 5px;
 margin:2px 4px 2px 0;font-size:12px}
.metrics{color:#555;font-size:12px;margin:3px 0}
.heat{display:flex;flex-wrap:wrap;gap:2px;margin:4px 0}
.heat div{width:52px;height:30px;font-size:9px;line-height:10px;color:#000;padding:1px;
 box-sizing:border-box;overflow:hidden;border-radius:2px}
.heat div.more{background:#eee;color:#555}
.files a{margin-right:8px;font-size:12px}
.legend{font-size:12px;color:#555}
.legend i{display:inline-block;width:60px;height:10px;vertical-align:middle;
 background:linear-gradient(90deg,hsl(120,70%,60%),hsl(60,70%,60%),hsl(0,70%,60%))}
"""

_JS = """
document.getElementById('only-problems').addEventListener('change', function (e) {
  document.querySelectorAll('.card').forEach(function (c) {
    c.style.display = (e.target.checked && c.dataset.problem === '0') ? 'none' : '';
  });
});
"""


def _png_size(path: Path) -> tuple[int, int] | None:
    # Width and height from the PNG header (IHDR), without decoding the image.
    try:
        with open(path, "rb") as f:
            head = f.read(24)
    except OSError:
        return None
    if len(head) < 24 or head[:8] != b"\x89PNG\r\n\x1a\n":
        return None
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")


def _thumb_style(path: Path, box: int = 128) -> str:
    """CSS that shows the first panel of a contact sheet (``preview.png`` is a row of views)."""
    size = _png_size(path)
    if not size or not size[1]:
        return ""
    w, h = size
    panels = max(1, round(w / h))
    scale = min(box / (w / panels), box / h)
    return f"width:{w * scale:.0f}px;height:{h * scale:.0f}px;max-width:none;max-height:none"


def _esc(x) -> str:
    return html.escape("" if x is None else str(x), quote=True)


def _heat_colour(mm: float, limit: float) -> str:
    # 0 -> green (hue 120), >= 2*limit -> red (hue 0), linear in between.
    t = max(0.0, min(1.0, mm / (2.0 * limit))) if limit > 0 else 1.0
    return f"hsl({120 * (1 - t):.0f},70%,60%)"


def _short(name: str) -> str:
    # Cell labels: "R eye out", "#37"
    for a, b in (("right_", "R "), ("left_", "L "), ("_outer", " out"), ("_inner", " in"),
                 ("upper_lip_top", "lip top"), ("ibug", "#"), ("_", " ")):
        name = name.replace(a, b)
    return name


def _heat_svg(res: dict, xy: dict, limit: float, size: int = 128) -> str:
    """Landmarks at their frontal head-frame position, coloured by residual (a face-shaped heat-map)."""
    pts = {k: xy[k] for k in res if k in xy}
    if len(pts) < 3:
        return ""
    xs = [p[0] for p in pts.values()]
    ys = [p[1] for p in pts.values()]
    x0, x1, y0, y1 = min(xs), max(xs), min(ys), max(ys)
    span = max(x1 - x0, y1 - y0, 1e-6)
    pad = 10

    def tx(x):
        return pad + (x - x0 + (span - (x1 - x0)) / 2) / span * (size - 2 * pad)

    def ty(y):  # head frame y up, SVG y down
        return pad + (y1 - y + (span - (y1 - y0)) / 2) / span * (size - 2 * pad)

    dots = "".join(
        f'<circle cx="{tx(p[0]):.1f}" cy="{ty(p[1]):.1f}" r="{4 if len(pts) < 20 else 3}" '
        f'fill="{_heat_colour(res[k], limit)}" stroke="#333" stroke-width="0.5">'
        f"<title>{_esc(k)}: {res[k]:.2f} mm</title></circle>"
        for k, p in sorted(pts.items(), key=lambda kv: res[kv[0]])
    )
    # a faint outline of the face the points span, for orientation
    cx, cy = tx((x0 + x1) / 2), ty((y0 + y1) / 2)
    rx, ry = max(tx(x1) - tx(x0), 20) / 2 + 8, max(ty(y0) - ty(y1), 20) / 2 + 8
    outline = f'<ellipse cx="{cx:.1f}" cy="{cy:.1f}" rx="{rx:.1f}" ry="{ry:.1f}" fill="none" stroke="#ccc"/>'
    return (f'<svg class="heatsvg" width="{size}" height="{size}" viewBox="0 0 {size} {size}" '
            f'role="img" aria-label="residual per landmark, frontal view">'
            f'<rect width="{size}" height="{size}" fill="#fafafa" stroke="#ddd"/>{outline}{dots}</svg>')


def _fmt(v, unit="", digits=2):
    return "–" if v is None else f"{v:.{digits}f}{unit}"


def _card(row: dict, out_root: Path, flag_text: dict, limit: float) -> str:
    name = row["name"]
    status = row["status"]
    flags = row.get("flags") or []
    problem = status != OK or bool(flags)
    cls = status + (" flagged" if status == OK and flags else "")
    head = out_root / name
    rel = lambda f: _esc(f"{Path(name).as_posix()}/{f}")  # noqa: E731  relative links work offline
    if status == OK and (head / "preview.png").is_file():
        style = _thumb_style(head / "preview.png")
        thumb = (f'<a href="{rel("preview.png")}" title="all views"><img src="{rel("preview.png")}" '
                 f'alt="{_esc(name)}" style="{style}"></a>')
    else:
        thumb = '<span style="margin:auto">no preview</span>'
    parts = [
        f'<div class="card {cls}" data-problem="{int(problem)}" data-name="{_esc(name)}">',
        f'<div class="thumb">{thumb}</div>',
        _heat_svg(row.get("landmark_residuals") or {}, row.get("landmark_xy") or {}, limit) if status == OK else "",
        '<div class="body">',
        f'<div><span class="name">{_esc(name)}</span><span class="status">{_esc(status)}</span>'
        f' <span class="metrics">{_fmt(row.get("seconds"), " s", 1)}</span></div>',
    ]
    if row.get("error"):
        parts.append(f'<div class="err">{_esc(row["error"])}</div>')
    if flags:
        parts.append("<div>" + "".join(
            f'<span class="flag" title="{_esc(flag_text.get(f, f))}">{_esc(flag_text.get(f, f))}</span>' for f in flags
        ) + "</div>")
    if status == OK:
        parts.append(
            '<div class="metrics">'
            f'landmarks: {_esc(row.get("landmarks"))} · residual at landmarks mean '
            f'{_fmt(row.get("landmark_residual_mean_mm"), " mm")}, max {_fmt(row.get("landmark_residual_max_mm"), " mm")}'
            f' · fit residual {_fmt(row.get("fit_residual_mean_mm"), " mm")}'
            f' · coverage {_fmt(None if row.get("coverage") is None else 100 * row["coverage"], " %", 0)}'
            f' · relaxed {_fmt(row.get("relaxed"), "", 0)}'
            "</div>"
        )
        res = row.get("landmark_residuals") or {}
        if res:
            worst = sorted(res.items(), key=lambda kv: -kv[1])
            shown = worst if len(worst) <= MAX_CELLS else worst[: MAX_CELLS - 4]  # the chart shows them all
            cells = "".join(
                f'<div style="background:{_heat_colour(v, limit)}" title="{_esc(k)}: {v:.2f} mm">'
                f"{_esc(_short(k))}<br><b>{v:.1f}</b></div>"
                for k, v in shown
            )
            if len(shown) < len(worst):
                cells += f'<div class="more">+{len(worst) - len(shown)} more<br>in the chart</div>'
            parts.append(f'<div class="heat" data-heat="{len(res)}">{cells}</div>')
        links = [f'<a href="{rel(f)}">{_esc(f)}</a>' for f in HEAD_FILES if (head / f).is_file()]
        if links:
            parts.append('<div class="files">' + "".join(links) + "</div>")
    parts.append("</div></div>")
    return "".join(parts)


def render_report(out_root, rows: list[dict], title: str = "headfit batch report") -> str:
    """The report page's HTML for ``rows`` (summary rows); sorted worst first."""
    out_root = Path(out_root)
    limit = QCThresholds().landmark_residual_mm
    rows = sorted(rows, key=severity)
    counts = {}
    for r in rows:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    n_flagged = sum(1 for r in rows if r["status"] == "ok" and r.get("flags"))
    cards = "\n".join(_card(r, out_root, FLAG_TEXT, limit) for r in rows)
    count_html = "".join(f"<span><b>{v}</b> {_esc(k)}</span>" for k, v in sorted(counts.items()))
    data = json.dumps([{"name": r["name"], "status": r["status"], "flags": r.get("flags") or []} for r in rows])
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{_esc(title)}</title>
<meta name="viewport" content="width=device-width, initial-scale=1">
<style>{_CSS}</style></head>
<body>
<h1>{_esc(title)}</h1>
<div class="counts"><span><b>{len(rows)}</b> scans</span>{count_html}<span><b>{n_flagged}</b> flagged</span></div>
<div class="bar"><label><input type="checkbox" id="only-problems"> only problems</label>
 · <a href="summary.csv">summary.csv</a> · <a href="summary.json">summary.json</a>
 · <span class="legend">residual per landmark: 0 <i></i> {2 * limit:.0f}+ mm</span></div>
<div id="cards">
{cards}
</div>
<script type="application/json" id="rows">{_esc(data)}</script>
<script>{_JS}</script>
</body></html>
"""


def write_report(out_root, rows: list[dict]) -> Path:
    """Write ``OUT_ROOT/report.html`` atomically; returns its path."""
    path = Path(out_root) / "report.html"
    write_text(path, render_report(out_root, rows))
    return path


if __name__ == "__main__":  # python -m adapt.batch.report_page OUT_ROOT: rebuild from summary.json
    root = Path(sys.argv[1])
    print(write_report(root, json.loads((root / "summary.json").read_text())["scans"]))
