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


def _pair_cost_grid(w, u, a, b, kappa, n=401):
    """Brute force over an n x n grid of (s, t): the minimiser's s and the cost."""
    s = np.linspace(0.0, 1.0, n)[:, None, None]
    t = np.linspace(0.0, 1.0, n)[None, :, None]
    d = (w - a) + s * u - t * (b - a)
    c = (d ** 2).sum(-1) + kappa ** 2 * ((u @ u) * (s[..., 0] - 0.5) ** 2
                                         + ((b - a) @ (b - a)) * (t[..., 0] - 0.5) ** 2)
    i, j = np.unravel_index(np.argmin(c), c.shape)
    return float(s[i, 0, 0]), float(c[i, j])


def test_segment_pair_param_is_the_regularised_closest_pair() -> None:
    """Random segment pairs: the kernel's s minimises the regularised cost (brute force on a
    grid agrees to the grid's spacing in cost), the numpy reference gives the same s."""
    from egonorm_core.egocentric_ref import pair_param_ref
    rng = np.random.default_rng(4)
    for _ in range(200):
        w, u, a, b = (rng.normal(size=3) * 0.1 for _ in range(4))
        s = geo.segment_pair_param(*w, *u, *a, *b, 0.1)
        assert s == pytest.approx(pair_param_ref(w, u, a, b, 0.1), abs=1e-9)
        s_grid, c_grid = _pair_cost_grid(w, u, a, b, 0.1)
        e = b - a
        # the kernel's s with its best t is at least as good as the grid's best
        ts = np.linspace(0.0, 1.0, 2001)
        d = (w - a) + s * u - ts[:, None] * e
        c = ((d ** 2).sum(-1) + 0.01 * ((u @ u) * (s - 0.5) ** 2 + (e @ e) * (ts - 0.5) ** 2)).min()
        assert c <= c_grid + 1e-9


def test_segment_pair_param_is_continuous_through_parallel() -> None:
    """A 9 cm hand turning through parallel to another hand 3 cm away: the related point
    moves continuously (no end-to-end jump), and at parallel it is the overlap's middle."""
    prev = None
    for ang in np.linspace(-0.3, 0.3, 601):
        u = 0.09 * np.array([np.cos(ang), np.sin(ang), 0.0])
        w = np.array([0.0, 0.0, 0.03])
        s = geo.segment_pair_param(*w, *u, 0.0, 0.0, 0.0, 0.09, 0.0, 0.0, 0.1)
        if prev is not None:
            assert abs(s - prev) < 0.02
        prev = s
    s = geo.segment_pair_param(0.0, 0.0, 0.03, 0.09, 0.0, 0.0, 0.0, 0.0, 0.0, 0.09, 0.0, 0.0, 0.1)
    assert s == pytest.approx(0.5, abs=1e-9)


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
