"""``headfit landmarks``: suggest, convert or check landmark files."""

HELP = "suggest, convert or check landmark files"


def register(sub):
    p = sub.add_parser("landmarks", help=HELP, description=HELP[0].upper() + HELP[1:] + ".")
    return p


def run(args) -> int:
    from adapt.errors import HeadfitError

    raise HeadfitError("not implemented yet", exit_code=3)
