"""Cleaning and repair (paper 2.2.1): each anomaly kind on crafted meshes, counts asserted."""

from __future__ import annotations

import numpy as np
import pytest

from companion.errors import UserError
from companion.terrain.clean import clean_mesh, connected_groups
from companion.terrain.mesh import make_mesh

# a unit square as two triangles, plus a second square 10 m away
SQUARE_V = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]
SQUARE_F = [[0, 1, 2], [0, 2, 3]]


def two_squares():
    v = np.array(SQUARE_V + [[x + 10, y, z] for x, y, z in SQUARE_V], dtype=float)
    f = np.array(SQUARE_F + [[a + 4, b + 4, c + 4] for a, b, c in SQUARE_F])
    return v, f


def test_clean_mesh_is_untouched():
    v, f = two_squares()
    out, rep = clean_mesh(make_mesh(v, f))
    assert (rep.duplicate_vertices, rep.welded_vertices, rep.zero_area_faces,
            rep.duplicate_faces, rep.unreferenced_vertices) == (0, 0, 0, 0, 0)
    assert out.faces.shape == (4, 3)


def test_duplicate_vertices_are_merged_and_restore_adjacency():
    v, f = two_squares()
    # the second triangle of square 1 uses copies of vertices 0 and 2: square looks split
    v = np.vstack([v, v[0], v[2]])
    f[1] = [8, 9, 3]
    assert connected_groups(f, len(v))[0] == 3
    out, rep = clean_mesh(make_mesh(v, f))
    assert rep.duplicate_vertices == 2
    assert len(out.vertices) == 8
    assert connected_groups(out.faces, len(out.vertices))[0] == 2


def test_near_coincident_vertices_are_welded_within_tolerance_only():
    v, f = two_squares()
    v = np.vstack([v, v[2] + [3e-4, 0, 0], v[6] + [5e-3, 0, 0]])  # one gap inside, one outside
    f[1] = [0, 8, 3]
    f[2] = [4, 5, 9]
    out, rep = clean_mesh(make_mesh(v, f), weld_tolerance=1e-3)
    assert rep.welded_vertices == 1  # the 0.3 mm copy, not the 5 mm one
    assert rep.unreferenced_vertices == 0
    assert len(out.vertices) == 9


def test_weld_chains_collapse_to_one_vertex():
    v = np.array([[0, 0, 0], [6e-4, 0, 0], [12e-4, 0, 0], [5, 0, 0], [0, 5, 0]], dtype=float)
    f = np.array([[0, 3, 4], [1, 3, 4], [2, 3, 4]])
    out, rep = clean_mesh(make_mesh(v, f), weld_tolerance=1e-3)
    assert rep.welded_vertices == 2
    assert rep.duplicate_faces == 2
    assert out.faces.shape == (1, 3)


def test_zero_area_faces_removed():
    v, f = two_squares()
    v = np.vstack([v, [0.5, 0, 0]])  # midpoint of edge 0-1: collinear triangle
    f = np.vstack([f, [0, 1, 8], [2, 2, 3], [5, 5, 5]])
    out, rep = clean_mesh(make_mesh(v, f))
    assert rep.zero_area_faces == 3
    assert rep.unreferenced_vertices == 1
    assert out.faces.shape == (4, 3)


def test_duplicate_faces_any_order_or_winding():
    v, f = two_squares()
    f = np.vstack([f, [1, 2, 0], [2, 1, 0], [4, 5, 6]])
    out, rep = clean_mesh(make_mesh(v, f))
    assert rep.duplicate_faces == 3
    assert out.faces.shape == (4, 3)
    np.testing.assert_array_equal(out.faces[:2], np.array(SQUARE_F))  # first kept, order kept


def test_welding_that_makes_faces_degenerate_counts_them():
    v = np.array([[0, 0, 0], [1, 0, 0], [1 + 1e-4, 0, 0], [0, 1, 0]], dtype=float)
    f = np.array([[0, 1, 3], [1, 2, 3]])  # second triangle is a 0.1 mm sliver
    out, rep = clean_mesh(make_mesh(v, f), weld_tolerance=1e-3)
    assert rep.welded_vertices == 1 and rep.zero_area_faces == 1
    assert out.faces.shape == (1, 3)


def test_everything_degenerate_is_an_error():
    v = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]], dtype=float)
    with pytest.raises(UserError, match="no valid triangles"):
        clean_mesh(make_mesh(v, [[0, 1, 2]]))


def test_bad_tolerance():
    v, f = two_squares()
    with pytest.raises(UserError, match="weld_tolerance"):
        clean_mesh(make_mesh(v, f), weld_tolerance=-1.0)


def test_groups_of_manhattan_match_the_data_readme(manhattan):
    assert manhattan.collider.n_groups == 1841
    assert manhattan.info()["faces"] == 358_283


def test_default_city_defects_are_all_found(default_city):
    from companion.terrain.citygen import CityConfig, generate_city

    injected = generate_city(CityConfig(seed=0)).injected
    rep = default_city.cleaning.as_dict()
    assert all(injected[k] > 0 for k in injected)
    assert {k: rep[k] for k in injected} == injected
