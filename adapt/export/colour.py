"""Colour science the texture bake and its measures share: sRGB to CIE L*a*b*.

Colour differences in this project (the fill's match to the seen skin, the resemblance
benchmark, the scalp's hair test) are CIE76 ΔE: Euclidean distances between ``to_lab`` values.
"""

from __future__ import annotations

import numpy as np

def to_lab(rgb) -> np.ndarray:
    """CIE L*a*b* (D65) of sRGB colours in [0, 1] (..., 3), float64.

    Examples
    --------
    White has L* 100, the sRGB mid grey about 53:

    >>> round(float(to_lab([1.0, 1.0, 1.0])[0]), 1), round(float(to_lab([0.5, 0.5, 0.5])[0]), 1)
    (100.0, 53.4)
    """
    c = np.asarray(rgb, float)
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    m = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]])
    xyz = lin @ m.T / np.array([0.95047, 1.0, 1.08883])
    f = np.where(xyz > (6 / 29) ** 3, np.cbrt(xyz), xyz / (3 * (6 / 29) ** 2) + 4 / 29)
    return np.stack([116 * f[..., 1] - 16, 500 * (f[..., 0] - f[..., 1]), 200 * (f[..., 1] - f[..., 2])], -1)
