"""``headfit batch``: adapt a whole folder of scan folders."""

HELP = "adapt a whole folder of scan folders"


def register(sub):
    p = sub.add_parser("batch", help=HELP, description=HELP[0].upper() + HELP[1:] + ".")
    return p


def run(args) -> int:
    from adapt.errors import HeadfitError

    raise HeadfitError("not implemented yet", exit_code=3)
