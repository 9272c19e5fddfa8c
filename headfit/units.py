"""Length units: the one table every stage reads (scans keep their own units; the head frame is
millimetres; glTF output is metres).

Examples
--------
>>> mm_per_unit("cm"), mm_to_units(25.4, "in"), mm_per_unit("inch")
(10.0, 1.0, 25.4)
>>> guess_units(0.21)
'm'
"""

from __future__ import annotations

import math

from headfit.errors import HeadfitError

#: Millimetres per unit, for every unit a scan, a landmark file or a prototype may be in
#: ("in" and "inch" are the same unit, both spellings occur in exporters' files).
MM_PER_UNIT = {"mm": 1.0, "cm": 10.0, "dm": 100.0, "m": 1000.0, "in": 25.4, "inch": 25.4}

#: The units :func:`guess_units` chooses between: what scanners and exporters write (decimetres
#: are in the table for completeness but no tool writes them, and they would take the guess
#: away from centimetres and inches for no gain).
GUESSED_UNITS = ("mm", "cm", "m", "in")

#: A scan's largest extent, in millimetres, that a head can have: a face-only scan is about
#: 120-250 mm across, a whole head 220-300 mm, a head with neck and shoulders up to ~600 mm.
HEAD_EXTENT_MM = (80.0, 800.0)

#: The typical extent a guess aims at when two units both give a plausible head (centimetres
#: and inches differ by only 2.54): the geometric middle of a face (150 mm) and a head (300 mm).
TYPICAL_EXTENT_MM = 220.0


def mm_per_unit(units: str, where=None) -> float:
    """Millimetres per ``units``; an unknown unit is one :class:`HeadfitError` line naming ``where``."""
    try:
        return MM_PER_UNIT[units]
    except (KeyError, TypeError):
        raise HeadfitError(f"unknown units {units!r} (expected one of {', '.join(MM_PER_UNIT)})",
                           path=where) from None


def mm_to_units(mm: float, units: str, where=None) -> float:
    """A length in millimetres expressed in ``units``."""
    return mm / mm_per_unit(units, where)


def guess_units(extent: float, default: str = "mm") -> str | None:
    """The unit that makes a head ``extent`` across (in the file's own numbers) head-sized.

    Parameters
    ----------
    extent : float
        The scan's largest extent (of its valid points) in its own, unknown units.
    default : str
        Kept whenever it gives a plausible head, so that files in the documented default never
        change meaning.

    Returns
    -------
    str or None
        ``default`` when it is plausible, else the unit of :data:`GUESSED_UNITS` that puts the
        extent within :data:`HEAD_EXTENT_MM` closest (by ratio) to :data:`TYPICAL_EXTENT_MM`;
        None when no unit does (not a head, or a broken file).
    """
    if not (math.isfinite(extent) and extent > 0):
        return None
    lo, hi = HEAD_EXTENT_MM
    if lo <= extent * MM_PER_UNIT[default] <= hi:
        return default
    fits = [u for u in GUESSED_UNITS if lo <= extent * MM_PER_UNIT[u] <= hi]
    if not fits:
        return None
    return min(fits, key=lambda u: abs(math.log(extent * MM_PER_UNIT[u] / TYPICAL_EXTENT_MM)))
