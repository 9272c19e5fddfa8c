"""Imported by the Blender scripts here before they import a glb.

Debian's Blender 3.4 glTF importer uses ``np.bool``, removed in the NumPy 1.24 it ships with
(its default "NORMALS" shading path); this restores the alias so the default import runs.
"""
import numpy as np

if not hasattr(np, "bool") or np.bool is not bool:
    try:
        np.bool = bool
    except Exception:
        pass
