"""``headfit animate``: render expression or keyframe animations to frames or a movie."""

HELP = "render expression or keyframe animations to frames or a movie"


def register(sub):
    p = sub.add_parser("animate", help=HELP, description=HELP[0].upper() + HELP[1:] + ".")
    return p


def run(args) -> int:
    from adapt.errors import HeadfitError

    raise HeadfitError("not implemented yet", exit_code=3)
