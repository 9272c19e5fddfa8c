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
import re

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


#: A scaled unit: a positive number and a unit of :data:`MM_PER_UNIT` ("50 mm": each of the
#: file's units is 50 mm), for files whose exporter chose a unit of its own.
_SCALED = re.compile(r"^\s*(\d+\.?\d*(?:[eE][-+]?\d+)?|\.\d+(?:[eE][-+]?\d+)?)\s*([A-Za-z]+)\s*$")


def mm_per_unit(units: str, where=None) -> float:
    """Millimetres per ``units``: a unit of :data:`MM_PER_UNIT` or a scaled one such as
    ``"50 mm"`` (each unit of the file is 50 mm); anything else is one :class:`HeadfitError`
    line naming ``where``.

    >>> mm_per_unit("m"), mm_per_unit("50 mm"), mm_per_unit("0.05 m"), mm_per_unit("2 in")
    (1000.0, 50.0, 50.0, 50.8)
    """
    if isinstance(units, str):
        if units in MM_PER_UNIT:
            return MM_PER_UNIT[units]
        m = _SCALED.match(units)
        if m and m.group(2) in MM_PER_UNIT and float(m.group(1)) > 0:
            return float(m.group(1)) * MM_PER_UNIT[m.group(2)]
    raise HeadfitError(f"unknown units {units!r} (expected one of {', '.join(MM_PER_UNIT)}, "
                       "or a number and one of them, such as \"50 mm\")", path=where) from None


def scaled_mm(mm: float) -> str:
    """A unit of ``mm`` millimetres as :func:`mm_per_unit` reads it, to two significant digits.

    >>> scaled_mm(49.7), scaled_mm(1234.0), scaled_mm(0.0312)
    ('50 mm', '1200 mm', '0.031 mm')
    """
    return f"{float(f'{mm:.2g}'):g} mm"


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
