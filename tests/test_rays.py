"""headfit.rays: scenes built from kept index rows answer exactly as plain ones."""

import numpy as np
import trimesh

from headfit import rays


def test_shared_faces_same_hits_and_rows_kept():
    s = trimesh.creation.icosphere(3, radius=20.0)
    rng = np.random.default_rng(1)
    o = rng.uniform(-25, 25, (2000, 3)) + [0, 0, 80.0]
    d = np.tile([0.0, 0.0, -1.0], (2000, 1)) + rng.normal(0, 0.05, (2000, 3))
    plain = rays.RayScene(s.vertices, s.faces).first(o, d)
    a = rays.RayScene(s.vertices * 1.1, s.faces, shared_faces=True)  # another shape, same topology
    b = rays.RayScene(s.vertices, s.faces, shared_faces=True)
    got = b.first(o, d)
    assert (plain[0] >= 0).mean() > 0.3
    for x, y in zip(plain, got):
        np.testing.assert_array_equal(x, y)
    assert rays._index_rows(s.faces) is rays._index_rows(np.array(s.faces))  # made once per topology
    assert a.first(o, d)[0].tolist() != got[0].tolist()  # the other scene is its own shape
