"""Exactness of the BVH queries against independent references, on crafted and real meshes."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.bench import sample_sweeps
from companion.errors import UserError
from companion.terrain.collision import TerrainCollider
from companion.terrain.fcl_backend import FclTerrain
from companion.terrain.mesh import make_mesh
from companion.terrain.reference import (
    brute_force_clearance,
    brute_force_sweep_hits,
    point_triangle_distance,
    segment_triangle_distance,
)

# a 10 m cube [0, 10]^3 as 12 triangles
CUBE_V = np.array([[x, y, z] for z in (0, 10) for y in (0, 10) for x in (0, 10)], dtype=float)
CUBE_F = np.array([
    [0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
    [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5],
])


@pytest.fixture(scope="module")
def cube():
    mesh = make_mesh(CUBE_V, CUBE_F)
    return mesh, TerrainCollider.from_mesh(mesh)


# -- grazing and tangent cases (exactly representable, so "exact" is well defined) ------------


@pytest.mark.parametrize(
    ("p0", "p1", "radius", "hit"),
    [
        ([-2, 5, 5], [-2, 5, 5], 2.0, True),  # static sphere tangent to the face x=0
        ([-2, 5, 5], [-2, 5, 5], 1.999999, False),
        ([-3, -5, 5], [-3, 15, 5], 3.0, True),  # segment parallel to a face, exactly r away
        ([-3, -5, 5], [-3, 15, 5], 2.9999999, False),
        ([-1, -1, 5], [-1, -1, 5], np.sqrt(2.0) + 1e-12, True),  # tangent to an edge
        ([-1, -1, 5], [-1, -1, 5], np.sqrt(2.0) - 1e-9, False),
        ([-1, -1, -1], [-1, -1, -1], np.sqrt(3.0) + 1e-12, True),  # tangent to a corner
        ([-1, -1, -1], [-1, -1, -1], np.sqrt(3.0) - 1e-9, False),
        ([-5, 5, 12], [15, 5, 12], 2.0, True),  # skims the roof at exactly r
        ([-5, 5, 12.5], [15, 5, 12.5], 2.0, False),
        ([-5, 5, 5], [15, 5, 5], 0.0, True),  # zero radius ray through the cube
        ([-5, 12, 5], [5, 12, 5], 0.0, False),
        ([5, 5, 5], [6, 6, 6], 1.0, False),  # inside, far from every face: not a triangle hit
        ([5, 5, 5], [5, 5, 9.5], 1.0, True),  # inside, reaching the roof
        ([-5, 5, 5], [-4, 5, 5], 4.0, True),  # end point grazes exactly
        ([-10, -10, 5], [20, 20, 5], 0.0, True),  # along the diagonal through the edges
    ],
)
def test_grazing_cases(cube, p0, p1, radius, hit):
    mesh, col = cube
    assert col.sweep_hits(np.array(p0, float), np.array(p1, float), radius) is hit
    assert brute_force_sweep_hits(mesh, np.array([p0], float), np.array([p1], float),
                                  radius)[0] == hit
    s, face = col.first_hits(np.array(p0, float), np.array(p1, float), radius)
    assert (face >= 0) is hit and bool(np.isfinite(s)) is hit


def test_first_hit_time_on_the_cube(cube):
    _, col = cube
    s, face = col.first_hits(np.array([-10.0, 5, 5]), np.array([10.0, 5, 5]), 2.0)
    assert s == pytest.approx(8.0 / 20.0, abs=1e-12)  # centre reaches x = -2
    assert face in (8, 9)  # the x = 0 wall
    s, _ = col.first_hits(np.array([-1.0, 5, 5]), np.array([10.0, 5, 5]), 2.0)
    assert s == 0.0  # already in contact at the start


def test_single_and_batch_agree(cube):
    _, col = cube
    p0 = np.array([[-5, 5, 5], [-5, 12, 5]], float)
    p1 = np.array([[15, 5, 5], [5, 12, 5]], float)
    np.testing.assert_array_equal(col.sweep_hits(p0, p1, [0.5, 0.5]), [True, False])
    assert col.sweep_hits(p0[1], p1[1], 2.5) is True


# -- random queries against the brute-force reference -----------------------------------------


def _random_queries(terrain, n, seed):
    return sample_sweeps(terrain.mesh.bounds(), n, np.random.default_rng(seed))


@pytest.mark.manhattan
def test_manhattan_10k_queries_match_bruteforce(manhattan):
    p0, p1, r = _random_queries(manhattan, 10_000, seed=11)
    got = manhattan.collider.sweep_hits(p0, p1, r)
    ref = brute_force_sweep_hits(manhattan.mesh, p0, p1, r)
    assert 0.02 < ref.mean() < 0.5  # the mix really exercises hits and misses
    assert int((got != ref).sum()) == 0


def test_default_city_10k_queries_match_bruteforce(default_city):
    p0, p1, r = _random_queries(default_city, 10_000, seed=12)
    got = default_city.collider.sweep_hits(p0, p1, r)
    ref = brute_force_sweep_hits(default_city.mesh, p0, p1, r)
    assert 0.01 < ref.mean() < 0.6
    assert int((got != ref).sum()) == 0


@pytest.mark.manhattan
def test_manhattan_near_surface_queries(manhattan):
    """Queries that start within a few metres of walls: the cases where misses would hide."""
    rng = np.random.default_rng(5)
    mesh = manhattan.mesh
    faces = rng.choice(len(mesh.faces), 3000)
    tri = mesh.triangles[faces]
    w = rng.dirichlet([1, 1, 1], 3000)
    on_surface = np.einsum("ij,ijk->ik", w, tri)
    p0 = on_surface + rng.normal(size=(3000, 3)) * 4.0
    p1 = p0 + rng.normal(size=(3000, 3)) * 10.0
    r = rng.uniform(0.5, 5.0, 3000)
    got = manhattan.collider.sweep_hits(p0, p1, r)
    ref = brute_force_sweep_hits(mesh, p0, p1, r)
    assert 0.2 < ref.mean() < 0.98
    assert int((got != ref).sum()) == 0


@pytest.mark.manhattan
def test_manhattan_first_hits_are_first_contacts(manhattan):
    p0, p1, r = _random_queries(manhattan, 3000, seed=13)
    col = manhattan.collider
    s, face = col.first_hits(p0, p1, r)
    hit = col.sweep_hits(p0, p1, r)
    np.testing.assert_array_equal(face >= 0, hit)
    idx = np.flatnonzero(hit)
    c = p0[idx] + s[idx, None] * (p1[idx] - p0[idx])
    tri = manhattan.mesh.triangles[face[idx]]
    dist = point_triangle_distance(c, tri)
    np.testing.assert_allclose(dist[s[idx] > 0], r[idx][s[idx] > 0], atol=1e-6)
    assert (dist <= r[idx] + 1e-9).all()
    # nothing is touched before s: the motion up to just before contact is clear
    early = np.clip(s[idx] - 1e-6, 0, None)
    pe = p0[idx] + early[:, None] * (p1[idx] - p0[idx])
    moving = s[idx] > 1e-5
    assert not col.sweep_hits(p0[idx][moving], pe[moving], r[idx][moving]).any()


@pytest.mark.manhattan
def test_manhattan_balled_sweeps_are_the_sweeps_of_a_walking_fleet(manhattan):
    """Random walks among the towers (steps of 0-3 m, a jump now and then, as a teleported
    vehicle would make): at every step the clear-ball sweep says what the plain sweep says,
    and most steps are answered by the balls alone."""
    col = manhattan.collider
    rng = np.random.default_rng(21)
    n, steps = 300, 120
    p, _, r = _random_queries(manhattan, n, seed=22)
    anchor, reach = np.zeros((n, 3)), np.zeros(n)
    inside = 0
    for _ in range(steps):
        q = p + rng.normal(size=(n, 3)) * rng.uniform(0.0, 1.5, (n, 1))
        jump = rng.random(n) < 0.01
        q[jump] += rng.normal(size=(int(jump.sum()), 3)) * 40.0
        held = reach.copy()
        got = col.sweep_hits_balled(p, q, r, anchor, reach, 30.0)
        np.testing.assert_array_equal(got, col.sweep_hits(p, q, r))
        inside += int((reach == held).sum())
        p = q
    assert inside > 0.5 * n * steps


@pytest.mark.manhattan
def test_manhattan_clearance_matches_bruteforce(manhattan):
    p0, _, _ = _random_queries(manhattan, 40, seed=14)
    dist, face = manhattan.collider.clearance(p0)
    np.testing.assert_allclose(dist, brute_force_clearance(manhattan.mesh, p0), atol=1e-9)
    assert (face >= 0).all()
    capped, cface = manhattan.collider.clearance(p0, max_distance=10.0)
    np.testing.assert_allclose(capped, np.minimum(dist, 10.0), atol=1e-9)
    assert ((cface >= 0) == (dist <= 10.0)).all()


@pytest.mark.manhattan
def test_manhattan_agrees_with_python_fcl_away_from_threshold(manhattan):
    p0, p1, r = _random_queries(manhattan, 1500, seed=15)
    ours = manhattan.collider.sweep_hits(p0, p1, r)
    fcl_hits = FclTerrain(manhattan.mesh).sweep_hits(p0, p1, r)
    # fcl's GJK narrow phase has its own tolerance; compare where the margin is clear
    clear_margin = ~manhattan.collider.sweep_hits(p0, p1, r + 1e-6) | \
        manhattan.collider.sweep_hits(p0, p1, np.maximum(r - 1e-6, 0))
    assert int((ours != fcl_hits)[clear_margin].sum()) == 0


# -- properties of the kernels ----------------------------------------------------------------

coord = st.floats(-20, 20, allow_nan=False, width=64)
point = st.tuples(coord, coord, coord)


@settings(max_examples=300, deadline=None)
@given(a=point, b=point, c=point, p=point, q=point)
def test_segment_triangle_distance_kernel_matches_reference(a, b, c, p, q):
    from companion.terrain._kernels import segment_triangle_dist2

    tri = np.array([a, b, c], float)
    area = np.linalg.norm(np.cross(tri[1] - tri[0], tri[2] - tri[0]))
    p0, p1 = np.array(p, float), np.array(q, float)
    if area < 1e-3:
        return  # degenerate triangles never reach the kernel (cleaning removes them)
    d2, s = segment_triangle_dist2(p0, p1 - p0, tri)
    ref = segment_triangle_distance(p0[None], p1[None], tri[None])[0]
    assert np.sqrt(d2) == pytest.approx(ref, abs=1e-7)
    # the reported parameter really is a closest point
    at_s = point_triangle_distance((p0 + s * (p1 - p0))[None], tri[None])[0]
    assert at_s == pytest.approx(ref, abs=1e-6)


@settings(max_examples=60, deadline=None)
@given(p=point, q=point, r=st.floats(0, 8))
def test_sweep_is_symmetric_and_monotone_in_radius(cube, p, q, r):
    mesh, col = cube
    p0, p1 = np.array(p, float), np.array(q, float)
    hit = col.sweep_hits(p0, p1, r)
    tris = mesh.vertices[mesh.faces]
    gap = segment_triangle_distance(np.repeat(p0[None], len(tris), 0),
                                    np.repeat(p1[None], len(tris), 0), tris).min()
    if abs(gap - r) > 1e-9:  # a contact at exactly the radius may round either way
        assert col.sweep_hits(p1, p0, r) == hit
    if hit:
        assert col.sweep_hits(p0, p1, r + 0.5)


# -- bad input --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("p0", "p1", "radius", "match"),
    [
        ([0, 0, 0], [1, 1, 1], -1.0, "radius"),
        ([0, 0, np.nan], [1, 1, 1], 1.0, "p0"),
        ([0, 0, 0], [1, np.inf, 1], 1.0, "p1"),
        ([0, 0], [1, 1], 1.0, "p0"),
        ([0, 0, 0], [1, 1, 1], np.nan, "radius"),
    ],
)
def test_bad_queries_raise_clear_errors(cube, p0, p1, radius, match):
    _, col = cube
    with pytest.raises(UserError, match=match):
        col.sweep_hits(np.array(p0, float), np.array(p1, float), radius)


def test_bad_clearance_queries(cube):
    _, col = cube
    with pytest.raises(UserError, match="points"):
        col.clearance(np.array([[0, 0, np.nan]]))
    with pytest.raises(UserError, match="max_distance"):
        col.clearance(np.zeros((1, 3)), max_distance=-1)
