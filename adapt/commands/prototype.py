"""``headfit prototype``: inspect, render or rebuild the prototype head."""

HELP = "inspect, render or rebuild the prototype head"


def register(sub):
    p = sub.add_parser("prototype", help=HELP, description=HELP[0].upper() + HELP[1:] + ".")
    return p


def run(args) -> int:
    from adapt.errors import HeadfitError

    raise HeadfitError("not implemented yet", exit_code=3)
