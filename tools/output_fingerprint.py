"""Fingerprint the outputs of ``headfit adapt`` on three generated scans, to show a refactor
changes no behaviour: ``python tools/output_fingerprint.py DIR`` writes the scans and outputs
into DIR and prints one sha256 per output file (report.json without its timings and paths).

Compare two runs with ``diff``. The scans come from the project's own simulator (demo heads of
seeds 0-2; the third at a 12 degree yaw), so nothing third-party is needed.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

VOLATILE = {"timings", "seconds", "total", "inputs", "glb_writer"}  # time and paths, not behaviour


def _stable(obj):
    if isinstance(obj, dict):
        return {k: _stable(v) for k, v in obj.items() if k not in VOLATILE}
    if isinstance(obj, list):
        return [_stable(v) for v in obj]
    return obj


def fingerprint(folder: Path) -> dict:
    out = {}
    for p in sorted(folder.iterdir()):
        if p.name == "report.json":
            data = json.dumps(_stable(json.loads(p.read_text())), sort_keys=True).encode()
        elif p.is_file():
            data = p.read_bytes()
        else:
            continue
        out[p.name] = hashlib.sha256(data).hexdigest()[:16]
    return out


def main(argv=None) -> int:
    from adapt.demo import make_demo_scan
    from adapt.pipeline import adapt_scan

    root = Path((argv or sys.argv[1:])[0])
    root.mkdir(parents=True, exist_ok=True)
    cases = [dict(seed=0), dict(seed=1), dict(seed=2, pose=(12, 0, 0))]
    for i, kw in enumerate(cases):
        scan = make_demo_scan(root / f"scan{i}", **kw)
        out = root / f"out{i}"
        adapt_scan(scan, out)
        for name, h in fingerprint(out).items():
            print(f"scan{i} {name} {h}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
