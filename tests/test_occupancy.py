import math

import numpy as np
import pytest

from uniwam_sim.occupancy import Grid, navigable, rasterize, segment_cells

RES = 0.05


def test_grid_conventions_world_to_cell_and_back():
    g = Grid(np.zeros((40, 60), dtype=bool), RES, (-1.0, 2.0))
    assert g.shape == (40, 60)
    # Cell (r, c) covers x in [ox + c*res, ...), y in [oy + r*res, ...).
    assert g.world_to_cell((-1.0, 2.0)) == (0, 0)
    assert g.world_to_cell((-1.0 + 3.5 * RES, 2.0 + 7.2 * RES)) == (7, 3)
    rows, cols = g.world_to_cell(np.array([[-0.999, 2.001], [1.999, 3.999]]))
    np.testing.assert_array_equal(rows, [0, 39])
    np.testing.assert_array_equal(cols, [0, 59])
    assert g.cell_center(0, 0) == pytest.approx((-1.0 + RES / 2, 2.0 + RES / 2))
    x, y = g.cell_center(np.array([1, 2]), np.array([3, 4]))
    np.testing.assert_allclose(x, -1.0 + (np.array([3, 4]) + 0.5) * RES)
    np.testing.assert_allclose(y, 2.0 + (np.array([1, 2]) + 0.5) * RES)
    assert g.contains((0.0, 3.0)) and not g.contains((-1.01, 3.0)) and not g.contains((0.0, 4.0))
    np.testing.assert_array_equal(g.contains(np.array([[0.0, 3.0], [5.0, 3.0]])), [True, False])
    # Outside the extent counts as occupied.
    assert g.is_occupied((5.0, 3.0)) and not g.is_occupied((0.0, 3.0))


def test_rasterize_boxes_and_circles():
    g = rasterize((2.0, 1.0), (0.0, 0.0), RES, boxes=[(0.5, 0.5, 0.0, 0.2, 0.1)],
                  circles=[(1.5, 0.5, 0.2)])
    assert g.shape == (20, 40)
    # Axis-aligned box: centres with |x-0.5| <= 0.2 and |y-0.5| <= 0.1.
    xs = (np.arange(40) + 0.5) * RES
    ys = (np.arange(20) + 0.5) * RES
    X, Y = np.meshgrid(xs, ys)
    box = (np.abs(X - 0.5) <= 0.2) & (np.abs(Y - 0.5) <= 0.1)
    circ = (X - 1.5) ** 2 + (Y - 0.5) ** 2 <= 0.04
    np.testing.assert_array_equal(g.occupied, box | circ)


def test_rasterize_rotated_box():
    g = rasterize((2.0, 2.0), (-1.0, -1.0), RES, boxes=[(0.0, 0.0, math.pi / 4, 0.6, 0.05)])
    assert g.is_occupied((0.3, 0.3)) and g.is_occupied((-0.3, -0.3))
    assert not g.is_occupied((0.3, -0.3)) and not g.is_occupied((0.5, 0.0))


def test_rejects_coarse_resolution_and_bad_shapes():
    with pytest.raises(ValueError, match="resolution"):
        rasterize((1, 1), (0, 0), 0.1)
    with pytest.raises(ValueError, match="resolution"):
        Grid(np.zeros((3, 3), bool), 0.06, (0, 0))
    with pytest.raises(ValueError, match="occupied"):
        Grid(np.zeros((3, 3)), RES, (0, 0))
    with pytest.raises(ValueError, match="boxes"):
        rasterize((1, 1), (0, 0), RES, boxes=[(0, 0, 0, 1)])


def test_navigable_clearance_from_walls_and_border():
    # 4 m x 2 m room, wall along x = 2 (cells whose centres have |x - 2| <= 0.1).
    g = rasterize((4.0, 2.0), (0.0, 0.0), RES, boxes=[(2.0, 1.0, 0.0, 0.1, 2.0)])
    r = 0.3
    nav = navigable(g, r)
    xs = (np.arange(g.shape[1]) + 0.5) * RES
    ys = (np.arange(g.shape[0]) + 0.5) * RES
    X, Y = np.meshgrid(xs, ys)
    # Occupied wall cells span centres 1.925..2.075, i.e. squares x in [1.9, 2.1].
    dist_wall = np.where(X < 2.0, 1.9 - X, X - 2.1)
    dist_border = np.minimum.reduce([X, 4.0 - X, Y, 2.0 - Y])
    expected = (np.minimum(dist_wall, dist_border) > r + 1e-9) & ~g.occupied
    np.testing.assert_array_equal(nav, expected)


def test_navigable_keep_component():
    g = rasterize((4.0, 2.0), (0.0, 0.0), RES, boxes=[(2.0, 1.0, 0.0, 0.1, 2.0)])
    nav = navigable(g, 0.2, keep_component_of=(1.0, 1.0))
    assert nav[:, :30].any() and not nav[:, 45:].any()
    with pytest.raises(ValueError, match="keep_component_of"):
        navigable(g, 0.2, keep_component_of=(2.0, 1.0))


def test_segment_cells_is_exact_supercover():
    rows, cols, t = segment_cells((0.01, 0.01), (0.14, 0.06), RES, (0.0, 0.0))
    # Crosses x = 0.05 at t ~ 0.31, y = 0.05 at t = 0.8, x = 0.10 at t ~ 0.69.
    assert list(zip(rows.tolist(), cols.tolist(), strict=True)) == [(0, 0), (0, 1), (0, 2), (1, 2)]
    assert t[0] == 0.0 and np.all(np.diff(t) > 0)


def test_room_layout_piece_lookup_names_the_valid_pieces():
    from uniwam_sim.errors import UnknownNameError
    from uniwam_sim.scenes.room import generate_room

    room = generate_room(3)
    first = room.pieces[0]
    assert room.piece(first.name) is first
    with pytest.raises(UnknownNameError, match=first.name) as e:
        room.piece(first.name + "_typo")
    assert isinstance(e.value, KeyError)  # callers catching KeyError still work
    assert "Did you mean" in str(e.value)
