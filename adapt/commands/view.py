"""``headfit view``: view an adapted head in the browser."""

HELP = "view an adapted head in the browser"


def register(sub):
    p = sub.add_parser("view", help=HELP, description=HELP[0].upper() + HELP[1:] + ".")
    return p


def run(args) -> int:
    from adapt.errors import HeadfitError

    raise HeadfitError("not implemented yet", exit_code=3)
