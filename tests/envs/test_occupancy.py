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


def test_clearance_and_keep_clear_cost_across_a_corridor():
    # a 1 m corridor; the agent's centre keeps 0.23 m off its walls: free cells at x = 0.25 .. 0.75
    occ = Occupancy.build(np.array(box(0, 1, 0, 10), float), [(0, 1, 0, 10)], np.zeros((0, 3)), 0.2,
                          margin=0.03, keep_clear=0.2)
    row = occ.to_cell(np.array([0.5, 5.0]))[0]
    free = occ.free[row]
    assert np.allclose(occ.origin[0] + np.flatnonzero(free) * 0.1, [0.25, 0.35, 0.45, 0.55, 0.65, 0.75])
    assert np.allclose(occ.clearance()[row][free], [0, 0.1, 0.2, 0.2, 0.1, 0])
    # 1 + 2 × (1 - clearance / 0.2): three times the length beside the walls, the length mid-corridor
    assert np.allclose(occ.move_cost()[row][free], [3, 2, 1, 1, 2, 3])
    occ.set_keep_clear(0.0)
    assert np.all(occ.move_cost() == 1)


def _doorway(keep_clear):
    # two rooms split at x = 5 by a wall with a 1 m doorway at z 4.5 .. 5.5
    walls = np.array(box(0, 10, 0, 10) + [[[5, 0], [5, 4.5]], [[5, 5.5], [5, 10]]], float)
    return Occupancy.build(walls, [(0, 10, 0, 10)], np.zeros((0, 3)), 0.2, keep_clear=keep_clear)


def test_keep_clear_plans_through_the_middle_of_a_doorway_and_leaves_metrics_alone():
    start, goal = np.array([[3.0, 2.0]]), np.array([[7.0, 2.0]])
    plain, kept = _doorway(0.0), _doorway(0.3)
    col = plain.to_cell(np.array([5.0, 5.0]))[1]

    def crossing(occ, plan):
        # where the best path from start to goal crosses the wall's line: the doorway cell
        # with the least cost from the start plus cost to the goal
        through = occ.distance_field(start, plan=plan)[:, col] + occ.distance_field(goal, plan=plan)[:, col]
        return occ.origin[1] + int(np.argmin(through)) * 0.1

    assert crossing(plain, plan=True) < 4.9      # hugs the frame's lower edge (free from z 4.78)
    assert 4.9 < crossing(kept, plan=True) < 5.1  # through the middle
    # the metric field does not depend on keep_clear; without it the plan field is the metric one
    assert np.array_equal(kept.distance_field(goal), plain.distance_field(goal))
    assert np.array_equal(plain.distance_field(goal, plan=True), plain.distance_field(goal))
    d, c = kept.distance_field(goal), kept.distance_field(goal, plan=True)
    ok = np.isfinite(d)
    assert np.all(c[ok] >= d[ok] - 1e-9) and np.all(c[ok] <= 3 * d[ok] + 1e-9)
