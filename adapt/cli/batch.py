"""``headfit batch``: adapt a whole folder of scan folders."""

import argparse
import json
import sys
import time

from headfit.atomic import check_output_dir

HELP = "adapt a whole folder of scan folders"

EPILOG = """\
Every subfolder of SCANS_ROOT holding a range file (.abs, .abs.gz, .exr, .tif, .tiff, .pfm,
.ply, .obj) is a scan; its head goes to OUT_ROOT/<scan name>/ exactly as `headfit adapt`
writes it. One bad scan never stops the batch: its one-line error is recorded and the rest go
on. OUT_ROOT/manifest.json (and its journal, appended after every scan) makes the batch
resumable: a rerun skips scans whose inputs, prototype, headfit version and options are
unchanged, redoes changed and failed ones; --force redoes all. Killing the batch (even
kill -9) loses nothing finished and leaves nothing half-written.

Written: OUT_ROOT/summary.csv, OUT_ROOT/summary.json (one row per scan: status, error, time,
residuals, coverage, QC flags) and OUT_ROOT/report.html (opens offline, worst first).

A scan that runs longer than --timeout (300 s by default) has its worker stopped and is
recorded as failed (error type Timeout); the scans beside it start again on a fresh worker.

Scans without landmarks.json are listed (status needs_landmarks) with the `headfit click`
command that clicks the whole folder, unless --auto-landmarks detects them (flagged for review).

exit status:
  0  every scan succeeded
  1  some scans failed (or need landmarks); see summary.csv
  2  usage error: bad SCANS_ROOT, unwritable OUT_ROOT, no scans, unreachable scheduler
"""


def register(sub):
    p = sub.add_parser(
        "batch",
        help=HELP,
        description=HELP[0].upper() + HELP[1:] + ".",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("scans_root", metavar="SCANS_ROOT", help="folder of scan folders")
    p.add_argument("-o", "--output", dest="out_root", metavar="OUT_ROOT", required=True,
                   help="output root: one folder per scan, manifest.json, summary.csv, report.html")
    p.add_argument("-j", "--jobs", dest="workers", type=int, default=2, metavar="N", help="local worker processes (default 2)")
    p.add_argument("--auto-landmarks", action="store_true",
                   help="detect landmarks for scans that have none (flagged for review)")
    p.add_argument("--force", action="store_true", help="redo every scan, even finished ones")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on a Dask cluster, e.g. tcp://host:8786 (paths must be shared)")
    p.add_argument("--prototype", metavar="PATH", help="prototype folder (default: the built-in head)")
    p.add_argument("--timeout", type=float, default=None, metavar="SECONDS",
                   help="stop a scan that runs longer than this and record it as failed "
                        "(default 300; 0: no limit; local workers only)")
    p.add_argument("--texture-size", type=int, default=None, metavar="N",
                   help="texture atlas side in texels: a power of two from 256 to 8192 (default 2048)")
    p.add_argument("--normal-map", action=argparse.BooleanOptionalAction, default=None,
                   help="bake the scan's relief into a normal map (default: yes; --no-normal-map: none)")
    p.add_argument("--lod", default=None, metavar="N", help="the skin's level of detail: 0 (default), 1 or 2")
    p.add_argument("--json", action="store_true", help="machine-readable progress: one JSON object per line")
    return p


def run(args) -> int:
    # lazy: the command line's start-up stays light; only this command needs the batch engine
    from adapt.batch.manifest import KIND
    from adapt.batch.runner import run_batch

    # the command line's output rule: also no missing parent folder (a typo makes no folders)
    check_output_dir(args.out_root, kind=KIND, deep=False)
    if args.texture_size is not None:
        from adapt.export.texture import check_texture_size  # lazy: as above

        check_texture_size(args.texture_size)  # before any scan: one line, exit 2
    if args.lod is not None:
        from adapt.fit.lod import check_lod  # lazy: as above

        args.lod = check_lod(args.lod) or None  # before any scan: one line, exit 2; 0 is the default (same keys)

    if args.json:
        progress = JsonProgress()
    elif sys.stdout.isatty():
        progress = RichProgress()
    else:
        progress = PlainProgress()
    result = run_batch(
        args.scans_root,
        args.out_root,
        workers=args.workers,
        auto_landmarks=args.auto_landmarks,
        force=args.force,
        scheduler=args.scheduler,
        prototype=args.prototype,
        progress=progress,
        **({} if args.timeout is None else {"timeout": args.timeout or None}),
        **({} if args.texture_size is None else {"texture_size": args.texture_size}),
        **({} if args.normal_map is None else {"normal_map": args.normal_map}),
        **({} if args.lod is None else {"lod": args.lod}),
    )
    return result.exit_code


# --- progress displays (imported only by run) ------------------------------------------------
class _Base:
    def __init__(self):
        self._time = time.perf_counter
        self.t0 = self._time()
        self.total = self.running = self.reused = 0

    def start(self, total, reused, running):
        self.t0 = self._time()
        self.total, self.reused, self.running = total, reused, running

    def eta(self, done):
        ran = done - self.reused
        left = self.total - done
        if ran <= 0 or left <= 0:
            return 0.0 if left <= 0 else None
        return (self._time() - self.t0) / ran * left

    def final_lines(self, result):
        c = result.counts
        lines = [
            f"{len(result.rows)} scans: {c['ok']} ok, {c['failed']} failed, {c['crashed']} crashed, "
            f"{c['needs_landmarks']} need landmarks ({result.reused} reused, {result.ran} run, "
            f"{result.seconds:.1f} s)"
        ]
        for r in result.rows:
            if r["status"] not in ("ok", "needs_landmarks"):
                lines.append(f"  {r['status']}: {r['name']}: {r['error']}")
        if result.needs_landmarks:
            lines.append(f"  no landmarks: {', '.join(result.needs_landmarks)}")
            lines.append(f"  click them with:  {result.click_command()}   (or rerun with --auto-landmarks)")
        elif result.auto_landmarks:
            lines.append(f"  automatic landmarks, please review: {', '.join(result.auto_landmarks)}")
            lines.append(f"  review them with:  {result.click_command()}")
        lines.append(f"summary: {result.summary_csv}")
        if result.report_html:
            lines.append(f"report:  {result.report_html}")
        return lines


def _fmt_eta(s):
    if s is None:
        return "?"
    m, s = divmod(int(round(s)), 60)
    return f"{m}:{s:02d}"


class PlainProgress(_Base):
    """One line per finished scan (for logs and pipes)."""

    def start(self, total, reused, running):
        super().start(total, reused, running)
        print(f"headfit batch: {total} scans, {reused} already done, {running} to run", flush=True)

    def update(self, row, done, total, failures):
        err = f"  {row['error']}" if row["status"] != "ok" else ""
        flags = f"  flags: {','.join(row['flags'])}" if row.get("flags") else ""
        print(f"[{done}/{total}] {row['status']:<8} {row['name']} ({row['seconds']:.1f} s, "
              f"ETA {_fmt_eta(self.eta(done))}, {len(failures)} failed){err}{flags}", flush=True)

    def finish(self, result):
        for line in self.final_lines(result):
            print(line, flush=True)


class JsonProgress(_Base):
    """One JSON object per line: events "start", "scan", "end"."""

    def _emit(self, obj):
        print(json.dumps(obj, default=str), flush=True)

    def start(self, total, reused, running):
        super().start(total, reused, running)
        self._emit({"event": "start", "total": total, "reused": reused, "to_run": running})

    def update(self, row, done, total, failures):
        self._emit({"event": "scan", "done": done, "total": total, "failed": len(failures),
                    "eta_seconds": self.eta(done), "name": row["name"], "status": row["status"],
                    "error": row["error"], "seconds": row["seconds"], "flags": row.get("flags", [])})

    def finish(self, result):
        self._emit({"event": "end", "counts": result.counts, "exit_code": result.exit_code,
                    "seconds": result.seconds, "summary": str(result.summary_csv),
                    "report": str(result.report_html) if result.report_html else None,
                    "needs_landmarks": result.needs_landmarks})


class RichProgress(_Base):
    """A rich progress bar with counts, ETA and the latest failures (interactive terminals)."""

    def __init__(self, console=None):
        super().__init__()
        self.console = console

    def start(self, total, reused, running):
        super().start(total, reused, running)
        # lazy: rich is only for interactive terminals; logs and --json never load it
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        self.console = self.console or Console()
        self.bar = Progress(
            TextColumn("[bold]headfit batch"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeRemainingColumn(),
            TextColumn("{task.fields[failed]}"),
            console=self.console,
        )
        self.bar.start()
        self.task = self.bar.add_task("scans", total=total, completed=reused, failed="")

    def update(self, row, done, total, failures):
        if row["status"] != "ok":
            from rich.markup import escape  # lazy: as in start

            self.console.print(f"[red]{row['status']}[/red] {escape(row['name'])}: {escape(row['error'])}")
        self.bar.update(self.task, completed=done,
                        failed=f"[red]{len(failures)} failed[/red]" if failures else "")

    def finish(self, result):
        if hasattr(self, "bar"):
            self.bar.stop()
        for line in self.final_lines(result):
            self.console.print(line, markup=False, highlight=False, soft_wrap=True) if self.console else print(line)
