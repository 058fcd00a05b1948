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


@pytest.mark.parametrize("name", ["child", "ogre"])
def test_mesh_tables_equal_the_separate_kernels_and_numpy(name: str) -> None:
    ch = load_character(name)
    G, P = ch.rest_world()
    rng = np.random.default_rng(3)
    verts = B.body_world(ch.body, G, P) + rng.normal(0.0, 0.01, size=(ch.body.tris.max() + 1, 3))
    tris = ch.body.tris.astype(np.int32)
    verts[tris[0, 1]] = verts[tris[0, 0]]  # one degenerate triangle: the identity frame
    nt, nv = len(tris), len(verts)
    got = (np.empty(6), np.empty((nt, 4)), np.empty((nv, 3)), np.empty((nt, 9)))
    geo.mesh_tables_into(verts, tris, *got)
    want = (np.empty(6), np.empty((nt, 4)), np.empty((nv, 3)), np.empty((nt, 9)))
    geo.bounds_into(verts, want[0])
    geo.triangle_spheres_into(verts, tris, want[1])
    geo.vertex_normals_into(verts, tris, want[2])
    geo.triangle_frames_into(verts, tris, want[3])
    for g, w in zip(got, want, strict=True):
        assert np.array_equal(g, w)  # the same values, bit for bit
    # and what they mean, from numpy
    a, b, c = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
    cross = np.cross(b - a, c - a)
    assert np.allclose(got[0], np.r_[verts.min(0), verts.max(0)], atol=0)
    cen = (a + b + c) / 3.0
    rad = np.max([np.linalg.norm(x - cen, axis=1) for x in (a, b, c)], axis=0)
    assert np.allclose(got[1], np.c_[cen, rad], atol=1e-12)
    acc = np.zeros_like(verts)
    for k in range(3):
        np.add.at(acc, tris[:, k], cross)
    assert np.allclose(got[2], acc / np.linalg.norm(acc, axis=1, keepdims=True), atol=1e-12)
    ok = np.linalg.norm(cross, axis=1) > 1e-12
    n = cross[ok] / np.linalg.norm(cross[ok], axis=1, keepdims=True)
    e1 = (b - a)[ok] / np.linalg.norm((b - a)[ok], axis=1, keepdims=True)
    assert np.allclose(got[3][ok], np.c_[e1, np.cross(n, e1), n], atol=1e-12)
    assert np.array_equal(got[3][0], np.eye(3).ravel())
