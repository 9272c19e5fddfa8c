"""Triangle orientation: the triangles a deformation turned over.

The global pre-warp (:mod:`adapt.fit.global_align`) is refused when it folds the prototype, and
the local fit (:mod:`adapt.fit.local`) relaxes the folds its ray hits make: both judge a fold
the same way, against reference normals of the undeformed skin.
"""

from __future__ import annotations

import numpy as np

from headfit.triangles import face_normals as _area_normals
from headfit.triangles import row_norms


def flipped_triangles(V, faces, ref_normals, cos_min: float = 0.0, area_min: float = 1e-10) -> np.ndarray:
    """Triangles whose normal turned against the reference (or that collapsed)."""
    n = _area_normals(V, faces)
    a = np.sqrt(np.einsum("ij,ij->i", n, n))
    ok = a > area_min
    cosang = np.einsum("ij,ij->i", n, ref_normals) / np.where(ok, a, 1)
    valid_ref = row_norms(ref_normals) > 0  # degenerate already in the reference: skip
    return valid_ref & (~ok | (cosang <= cos_min))

