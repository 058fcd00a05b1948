"""Geometry kernels against plain-numpy references: closest points and the inside test."""

from __future__ import annotations

import numpy as np
import pytest
from egonorm_server.characters import load_character

from egonorm_core import body as B
from egonorm_core import body_reference as R
from egonorm_core import geometry as geo
from egonorm_core.egocentric_ref import closest_on_triangle_ref


@pytest.mark.parametrize("name", ["adult", "ogre"])
def test_mesh_sign_agrees_with_winding_number(name: str) -> None:
    ch = load_character(name)
    G, P = ch.rest_world()
    verts = B.body_world(ch.body, G, P)
    tris = ch.body.tris.astype(np.int32)
    spheres = np.empty((len(tris), 4))
    geo.triangle_spheres_into(verts, tris, spheres)
    vn = np.empty_like(verts)
    geo.vertex_normals_into(verts, tris, vn)
    nbr = geo.triangle_neighbors(tris)
    assert (nbr >= 0).all()  # closed mesh: every edge has a neighbour
    rng = np.random.default_rng(11)
    lo, hi = verts.min(0) - 0.15, verts.max(0) + 0.15
    pts = rng.uniform(lo, hi, size=(400, 3))
    disagree = 0
    for p in pts:
        d, qx, qy, qz, t = geo.mesh_signed_distance(verts, tris, spheres, vn, nbr, *p)
        ref = min(R.point_triangle_distance(p, *verts[tr]) for tr in tris)
        assert abs(abs(d) - ref) < 1e-9
        inside = R.winding_number(verts, tris, p) > 0.5
        if ref > 1e-6 and (d < 0) != inside:
            disagree += 1
    # the head blob and the torso overlap: points inside both parts near one part's surface
    # are the only place where a nearest-feature sign and the winding number may differ
    assert disagree <= 2, disagree


def test_closest_point_matches_reference() -> None:
    rng = np.random.default_rng(5)
    for _ in range(500):
        a, b, c, p = rng.normal(size=(4, 3))
        got = np.array(geo.closest_on_triangle(*p, *a, *b, *c))
        want = closest_on_triangle_ref(p, a, b, c)
        assert np.allclose(got @ np.array([a, b, c]), want @ np.array([a, b, c]), atol=1e-9)
