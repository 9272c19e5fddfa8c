"""``headfit click``: click landmarks on scans in the browser."""

HELP = "click landmarks on scans in the browser"


def register(sub):
    p = sub.add_parser(
        "click", help=HELP, description=HELP[0].upper() + HELP[1:] + ". Serves a local page (127.0.0.1 only, "
        "per-session token) showing each scan's reflectance; saves landmarks.json in each scan folder.")
    p.add_argument("scans", nargs="+", metavar="SCAN_DIR", help="scan folders, or folders of scan folders")
    p.add_argument("--redo", action="store_true", help="revisit scans that already have the six landmarks")
    p.add_argument("--no-browser", action="store_true", help="do not open a browser; print the URL")
    p.add_argument("--no-suggest", action="store_true", help="do not pre-place automatic suggestions")
    p.add_argument("--port", type=int, default=0, help="port on 127.0.0.1 (default: a free one)")
    return p


def run(args) -> int:
    # lazy: the command line's start-up stays light; only this command needs the page
    from adapt.click.session import ClickSession, format_summary
    from adapt.scan.discovery import expand_scan_dirs
    from landmarks import auto

    scans = expand_scan_dirs(args.scans)
    sess = ClickSession(scans, redo=args.redo, suggest=not args.no_suggest, port=args.port)
    if not args.no_suggest and not auto.available():
        print(f"headfit click: no suggestions: {auto.unavailable_message()}")
    if not sess.todo:
        print("headfit click: every scan already has the six landmarks (use --redo to revisit)")
        sess.close()
        return 0
    summary = sess.serve(open_browser=not args.no_browser)
    print(format_summary(summary))
    return 0
