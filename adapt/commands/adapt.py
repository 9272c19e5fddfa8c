"""``headfit adapt``: adapt the prototype head to one scan folder."""

HELP = "adapt the prototype head to one scan folder"


def register(sub):
    p = sub.add_parser("adapt", help=HELP, description=HELP[0].upper() + HELP[1:] + ".")
    return p


def run(args) -> int:
    from adapt.errors import HeadfitError

    raise HeadfitError("not implemented yet", exit_code=3)
