"""``headfit click``: click landmarks on scans in the browser."""

HELP = "click landmarks on scans in the browser"


def register(sub):
    p = sub.add_parser("click", help=HELP, description=HELP[0].upper() + HELP[1:] + ".")
    return p


def run(args) -> int:
    from adapt.errors import HeadfitError

    raise HeadfitError("not implemented yet", exit_code=3)
