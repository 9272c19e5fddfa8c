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
