"""Occupancy grid and geodesic distances on hand-made layouts."""

import numpy as np
import pytest

from entl.envs.occupancy import Occupancy, segments_cross


def box(x0, x1, z0, z1):
    return [[[x0, z0], [x1, z0]], [[x1, z0], [x1, z1]], [[x1, z1], [x0, z1]], [[x0, z1], [x0, z0]]]


def test_geodesic_within_two_percent_of_straight_line_in_empty_room():
    occ = Occupancy.build(np.array(box(0, 10, 0, 10), float), [(0, 10, 0, 10)], np.zeros((0, 3)), 0.2)
    goal = np.array([2.03, 2.07])
    field = occ.distance_field(goal[None])
    pts = np.random.default_rng(0).uniform(1, 9, (3000, 2))
    e = np.linalg.norm(pts - goal, axis=1)
    pts, e = pts[e > 1.0], e[e > 1.0]
    ratio = occ.lookup(field, pts) / e
    assert ratio.min() >= 0.999
    assert ratio.max() <= 1.02


def test_wall_forces_a_detour():
    # a wall across the room at x=5 from z=0 to z=8; open gap at the top (z 8..10)
    walls = np.array(box(0, 10, 0, 10) + [[[5, 0], [5, 8]]], float)
    occ = Occupancy.build(walls, [(0, 10, 0, 10)], np.zeros((0, 3)), 0.2)
    field = occ.distance_field(np.array([[7.0, 1.0]]))
    d = float(occ.lookup(field, np.array([3.0, 1.0])))
    # shortest path goes around the wall's end at (5, 8), keeping the agent's clearance (0.28 m)
    around = np.hypot(2, 7.28) * 2
    assert around <= d <= around * 1.05
    assert not occ.is_free(np.array([5.0, 4.0]))


def test_obstacle_cells_are_not_free_and_cross_test():
    occ = Occupancy.build(np.array(box(0, 4, 0, 4), float), [(0, 4, 0, 4)], np.array([[2.0, 2.0, 0.3]]), 0.2)
    assert not occ.is_free(np.array([2.0, 2.0]))
    assert occ.is_free(np.array([1.0, 1.0]))
    segs = np.array([[[1.0, -1.0], [1.0, 1.0]]])
    assert segments_cross(np.array([[0.0, 0.0]]), np.array([[2.0, 0.0]]), segs).all()
    assert not segments_cross(np.array([[0.0, 0.0]]), np.array([[0.5, 0.0]]), segs).any()


@pytest.mark.parametrize("reach", [1, 2])
def test_lookup_at_cell_centre_is_the_field(reach):
    occ = Occupancy.build(np.array(box(0, 3, 0, 3), float), [(0, 3, 0, 3)], np.zeros((0, 3)), 0.2)
    field = occ.distance_field(np.array([[1.5, 1.5]]))
    rc = np.argwhere(occ.free)[10]
    assert occ.lookup(field, occ.cell_center(rc), reach=reach) == pytest.approx(field[rc[0], rc[1]], abs=1e-9)


def test_lookup_of_a_point_pressed_against_a_wall_is_finite():
    # the agent can stand closer to a wall than the inflated grid's clearance: no free cell lies
    # within the default reach (0.2 m), and the distance must still be the detour's, not infinite
    walls = np.array(box(0, 10, 0, 10) + [[[5, 0], [5, 8]]], float)
    occ = Occupancy.build(walls, [(0, 10, 0, 10)], np.zeros((0, 3)), 0.2)
    field = occ.distance_field(np.array([[7.0, 1.0]]))
    free_edge, pressed = np.array([4.7, 1.0]), np.array([4.97, 1.0])
    assert occ.is_free(free_edge) and not np.isfinite(occ._lookup(field, pressed, 2))
    d, d_edge = float(occ.lookup(field, pressed)), float(occ.lookup(field, free_edge))
    # within the hop to the free cells 0.27-0.35 m away of the edge's distance (the detour of
    # ~15 m), never the 2 m of a hop through the wall to the goal's side
    assert abs(d - d_edge) <= 0.35 and d > 15
