"""headfit's ground floor: what every stage shares and nothing else.

Errors for the user (:mod:`headfit.errors`), safe atomic outputs (:mod:`headfit.atomic`), the
in-process caches' one policy (:mod:`headfit.memo`), ray casting (:mod:`headfit.rays`), mesh
Laplacians (:mod:`headfit.laplacian`) and the local HTTP helpers of the browser pages
(:mod:`headfit.localhttp`). It imports nothing of ``adapt``, ``landmarks`` or ``prototype``:
they all build on it.
"""

__version__ = "0.1.0"
