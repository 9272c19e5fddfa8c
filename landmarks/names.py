"""Landmark names shared by every stage.

*Right* is the subject's right, which is the image's left in a frontal view (−x in the head
frame). iBUG / Multi-PIE numbering is 1-based: ``ibug37`` is the right eye's outer corner,
``ibug49`` the right mouth corner, ``ibug52`` the top of the upper lip, ``ibug28`` the nasion
and ``ibug34`` the subnasale.
"""

PAPER_SIX = (
    "right_eye_outer",
    "right_eye_inner",
    "left_eye_inner",
    "left_eye_outer",
    "upper_lip_top",
    "hairline",
)

#: The clicks an adaptation cannot do without. The hairline, the least reliable of the six (it
#: recedes, hides under a fringe, is not in iBUG-68), is estimated from the eyes and the upper
#: lip by the facial thirds when it is absent (:func:`adapt.fit.global_align.hairline_similarity`).
REQUIRED = PAPER_SIX[:5]

IBUG68 = tuple(f"ibug{i:02d}" for i in range(1, 69))

DESCRIPTIONS = {
    "right_eye_outer": "outer corner of the subject's right eye (image left)",
    "right_eye_inner": "inner corner of the subject's right eye (image left)",
    "left_eye_inner": "inner corner of the subject's left eye (image right)",
    "left_eye_outer": "outer corner of the subject's left eye (image right)",
    "upper_lip_top": "centre of the upper lip's outer contour (top of the Cupid's bow dip)",
    "hairline": "trichion: hairline on the midline of the forehead",
}


def ibug(i: int) -> str:
    """Name of the 1-based iBUG point ``i`` (``ibug(37) == 'ibug37'``)."""
    if not 1 <= i <= 68:
        raise ValueError(f"iBUG index {i} outside 1..68")
    return f"ibug{i:02d}"


def _ibug_mirror_pairs():
    # left/right correspondences of the 68-point scheme (1-based), used to swap sides
    pairs = [(i, 18 - i) for i in range(1, 9)]                      # jaw line
    pairs += [(18, 27), (19, 26), (20, 25), (21, 24), (22, 23)]     # eyebrows
    pairs += [(32, 36), (33, 35)]                                   # nostrils
    pairs += [(37, 46), (38, 45), (39, 44), (40, 43), (41, 48), (42, 47)]  # eyes
    pairs += [(49, 55), (50, 54), (51, 53), (56, 60), (57, 59)]     # outer lips
    pairs += [(61, 65), (62, 64), (66, 68)]                         # inner lips
    m = {}
    for a, b in pairs:
        m[ibug(a)], m[ibug(b)] = ibug(b), ibug(a)
    return m


#: ``ibugNN`` -> its mirror image across the face's midline (points on the midline map to themselves).
IBUG_MIRROR = _ibug_mirror_pairs()

#: The paper's six as iBUG-68 points (hairline has no iBUG equivalent).
PAPER_SIX_IBUG = {
    "right_eye_outer": "ibug37",
    "right_eye_inner": "ibug40",
    "left_eye_inner": "ibug43",
    "left_eye_outer": "ibug46",
    "upper_lip_top": "ibug52",
}


def required_from_ibug(points: dict, required=PAPER_SIX[:5]) -> tuple[dict, list]:
    """Fill the required points a file lacks from their iBUG-68 equivalents (:data:`PAPER_SIX_IBUG`).

    An iBUG-68 annotation (a ``.pts`` file, a detector's output, an ``.npy`` array) has no
    paper names; five of the six are iBUG points (the hairline is estimated when absent).

    Returns
    -------
    points : dict
        A new dict: ``points`` plus each missing required name whose iBUG point is there.
    taken : list of str
        The names filled in this way (empty when nothing was missing or nothing could be).

    Examples
    --------
    >>> pts, taken = required_from_ibug({"ibug37": (1, 2), "ibug40": (3, 4)})
    >>> taken, pts["right_eye_outer"]
    (['right_eye_outer', 'right_eye_inner'], (1, 2))
    """
    out = dict(points)
    taken = [n for n in required if n not in points and PAPER_SIX_IBUG.get(n) in points]
    for n in taken:
        out[n] = points[PAPER_SIX_IBUG[n]]
    return out, taken
