"""``headfit demo``: simulate a scan of a varied head, adapt the prototype to it, write the outputs."""

HELP = "simulate a scan of a varied head, adapt the prototype to it, write the outputs"


def register(sub):
    p = sub.add_parser("demo", help=HELP, description=HELP[0].upper() + HELP[1:] + ".")
    return p


def run(args) -> int:
    from adapt.errors import HeadfitError

    raise HeadfitError("not implemented yet", exit_code=3)
