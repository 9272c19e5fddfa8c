"""``headfit mesh``: mesh a scan folder into the clean, textured target mesh F*."""

HELP = "mesh a scan folder into the clean, textured target mesh F*"


def register(sub):
    p = sub.add_parser("mesh", help=HELP, description=HELP[0].upper() + HELP[1:] + ".")
    return p


def run(args) -> int:
    from adapt.errors import HeadfitError

    raise HeadfitError("not implemented yet", exit_code=3)
