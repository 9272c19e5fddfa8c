"""Length units: the one table every stage reads (scans keep their own units; the head frame is
millimetres; glTF output is metres).

Examples
--------
>>> mm_per_unit("cm"), mm_to_units(25.4, "in")
(10.0, 1.0)
"""

from __future__ import annotations

from headfit.errors import HeadfitError

#: Millimetres per unit, for every unit a scan, a landmark file or a prototype may be in.
MM_PER_UNIT = {"mm": 1.0, "cm": 10.0, "dm": 100.0, "m": 1000.0, "in": 25.4}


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
