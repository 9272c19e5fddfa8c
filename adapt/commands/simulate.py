"""``headfit simulate``: simulate a range scanner: mesh in, scan folder out."""

HELP = "simulate a range scanner: mesh in, scan folder out"


def register(sub):
    p = sub.add_parser("simulate", help=HELP, description=HELP[0].upper() + HELP[1:] + ".")
    return p


def run(args) -> int:
    from adapt.errors import HeadfitError

    raise HeadfitError("not implemented yet", exit_code=3)
