"""``headfit export``: re-export an adapted head (glb, obj, ...)."""

HELP = "re-export an adapted head (glb, obj, ...)"


def register(sub):
    p = sub.add_parser("export", help=HELP, description=HELP[0].upper() + HELP[1:] + ".")
    return p


def run(args) -> int:
    from adapt.errors import HeadfitError

    raise HeadfitError("not implemented yet", exit_code=3)
