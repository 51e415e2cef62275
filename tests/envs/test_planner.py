"""The expert planner on hand-made layouts, with an exact stand-in for the simulator's motion."""

import math
import signal

import numpy as np
import pytest

from entl.envs.occupancy import Occupancy
from entl.envs.world import MOVE_AHEAD, ROTATE_LEFT, ROTATE_RIGHT, STEP, STOP, TURN
from entl.expert.explore import ExploringPointExpert, SeenMap
from entl.expert.planner import PointGoal, expert_action


class GridWorld:
    """The parts of ``HouseWorld`` the planner reads, moving exactly (no GL needed)."""

    def __init__(self, walls, rooms, start, heading=0.0):
        self.walls = np.asarray(walls, float)
        self.occupancy = Occupancy.build(self.walls, rooms, np.zeros((0, 3)), 0.2, margin=0.08)
        self.xz = np.asarray(start, float)
        self.agent = type("A", (), {"dir": heading})()
        self.path = 0.0

    def agent_xz(self):
        return self.xz

    def fits(self, xz):
        """The exact test: a disc of the agent's radius (0.2 m) clear of every wall segment."""
        a, b = self.walls[:, 0], self.walls[:, 1]
        t = np.clip(np.einsum("ij,ij->i", xz - a, b - a) / np.einsum("ij,ij->i", b - a, b - a), 0, 1)
        return bool(np.hypot(*(a + t[:, None] * (b - a) - xz).T).min() >= 0.2)

    def apply(self, action):
        if action == MOVE_AHEAD:
            nxt = self.xz + STEP * np.array([math.cos(self.agent.dir), -math.sin(self.agent.dir)])
            assert self.fits(nxt), "the planner walked into a wall"
            self.path += STEP
            self.xz = nxt
        elif action in (ROTATE_LEFT, ROTATE_RIGHT):
            self.agent.dir += math.radians(TURN) * (1 if action == ROTATE_LEFT else -1)


def box(x0, x1, z0, z1):
    return [[[x0, z0], [x1, z0]], [[x1, z0], [x1, z1]], [[x1, z1], [x0, z1]], [[x0, z1], [x0, z0]]]


def drive(world, goal, limit=500):
    for _ in range(limit):
        a = expert_action(world, goal)
        if a == STOP:
            return True
        world.apply(a)
    return False


@pytest.mark.parametrize("start,goal", [((1, 1), (8, 8)), ((8, 2), (1.5, 7)), ((5, 5), (5.1, 5.1))])
def test_open_room_reaches_goal_on_a_near_straight_path(start, goal):
    w = GridWorld(box(0, 10, 0, 10), [(0, 10, 0, 10)], start, heading=1.0)
    g = PointGoal(w, goal)
    assert drive(w, g)
    assert np.linalg.norm(w.xz - goal) < 0.2
    straight = np.linalg.norm(np.subtract(goal, start))
    assert w.path <= straight * 1.05 + STEP


def test_wall_with_gap_goes_through_the_gap():
    # wall at x=5 with a 1 m doorway at z in [4.5, 5.5]
    walls = box(0, 10, 0, 10) + [[[5, 0], [5, 4.5]], [[5, 5.5], [5, 10]]]
    w = GridWorld(walls, [(0, 10, 0, 10)], (2, 1), heading=0.0)
    g = PointGoal(w, (8, 1))
    assert drive(w, g)
    geodesic = float(w.occupancy.lookup(g.field, np.array([2.0, 1.0])))
    assert geodesic > 8  # had to go through the door
    assert w.path <= geodesic * 1.06 + STEP


def test_keeping_clear_goes_through_the_middle_of_the_doorway():
    walls = box(0, 10, 0, 10) + [[[5, 0], [5, 4.5]], [[5, 5.5], [5, 10]]]
    crossings = {}
    for keep_clear in (0.0, 0.3):
        w = GridWorld(walls, [(0, 10, 0, 10)], (2, 1), heading=0.0)
        w.occupancy.set_keep_clear(keep_clear)
        g = PointGoal(w, (8, 1))
        xs = []
        for _ in range(500):
            a = expert_action(w, g)
            if a == STOP:
                break
            before = w.xz.copy()
            w.apply(a)
            if (before[0] - 5) * (w.xz[0] - 5) <= 0 and a == MOVE_AHEAD:
                xs.append(float(np.interp(5, [before[0], w.xz[0]], [before[1], w.xz[1]])))
        assert a == STOP and len(xs) == 1
        crossings[keep_clear] = xs[0]
        # where it keeps clear the path is a little longer, never much
        assert w.path <= float(w.occupancy.lookup(g.field, np.array([2.0, 1.0]))) * (1.06 if keep_clear == 0 else 1.15) + STEP
    assert crossings[0.0] < 4.85            # past the frame's lower edge (free from z 4.78)
    assert 4.85 < crossings[0.3] < 5.15     # through the middle


def test_exploring_expert_keeps_the_maps_clearance():
    walls = box(0, 10, 0, 10) + [[[5, 0], [5, 10]]]
    occ = Occupancy.build(np.asarray(walls, float), [(0, 10, 0, 10)], np.zeros((0, 3)), 0.2, keep_clear=0.3)
    seen = SeenMap(occ)
    assert seen.belief.keep_clear == 0.3
    assert seen.observe(np.array([2.0, 5.0]), 0.0)  # the wall came into view: a new belief map
    assert seen.belief.keep_clear == 0.3


def test_u_shaped_corridor():
    walls = box(0, 6, 0, 6) + [[[2, 0], [2, 4]], [[4, 2], [4, 6]]]
    w = GridWorld(walls, [(0, 6, 0, 6)], (1, 1), heading=math.pi)
    g = PointGoal(w, (5, 1))
    assert drive(w, g)
    geodesic = float(w.occupancy.lookup(g.field, np.array([1.0, 1.0])))
    assert w.path <= geodesic * 1.08 + STEP


# -- the exploring expert: plans over what it has seen ---------------------------------------
def test_seen_map_sees_what_is_in_view_and_nothing_behind_a_wall():
    walls = box(0, 10, 0, 10) + [[[5, 0], [5, 10]]]  # a solid wall at x = 5
    occ = Occupancy.build(np.asarray(walls, float), [(0, 10, 0, 10)], np.zeros((0, 3)), 0.2, margin=0.08)
    seen = SeenMap(occ)
    assert seen.observe(np.array([2.0, 5.0]), 0.0)  # facing +x: the wall's blocked cells came into view

    def cell(x, z):
        return tuple(occ.to_cell(np.array([x, z])))

    assert seen.seen[cell(4.0, 5.0)] and seen.belief.free[cell(4.0, 5.0)]         # free, in view
    assert seen.seen[cell(4.9, 5.0)] and not seen.belief.free[cell(4.9, 5.0)]     # the wall, in view
    assert not seen.seen[cell(6.0, 5.0)] and seen.belief.free[cell(6.0, 5.0)]     # behind it: unknown, free
    assert not seen.seen[cell(2.0, 8.0)]                                         # outside the field of view
    assert seen.seen[cell(1.7, 5.0)]                                             # beside the agent
    assert not seen.observe(np.array([2.0, 5.0]), 0.0)  # the same view again changes nothing


def test_the_exploring_expert_heads_for_the_goal_then_searches_round_the_wall():
    # a wall at x = 5 whose only doorway is at the far end, z in [8.5, 9.5]
    walls = box(0, 10, 0, 10) + [[[5, 0], [5, 8.5]], [[5, 9.5], [5, 10]]]
    start, goal = (0.5, 2.0), (8.0, 2.0)
    planner = GridWorld(walls, [(0, 10, 0, 10)], start, heading=0.0)
    explorer = GridWorld(walls, [(0, 10, 0, 10)], start, heading=0.0)
    g = PointGoal(planner, goal)
    e = ExploringPointExpert(explorer, goal)
    # the wall is out of range: the explorer goes straight for the goal, the planner for the door
    assert e(explorer) == MOVE_AHEAD and expert_action(planner, g) != MOVE_AHEAD
    assert drive(planner, g)
    for _ in range(1000):
        a = e(explorer)
        if a == STOP:
            break
        explorer.apply(a)  # asserts it never walks into a wall
    assert np.linalg.norm(explorer.xz - goal) < 0.2
    # the search costs a detour, but it finds the door without dithering
    assert planner.path < explorer.path < planner.path * 1.6


def test_frontier_is_the_seen_free_edge_of_the_unseen():
    occ = Occupancy.build(np.asarray(box(0, 10, 0, 10), float), [(0, 10, 0, 10)], np.zeros((0, 3)), 0.2, margin=0.08)
    seen = SeenMap(occ)
    seen.observe(np.array([2.0, 5.0]), 0.0)
    f = seen.frontier(np.array([2.0, 5.0]))
    assert f.any() and (seen.seen & occ.free)[f].all()  # seen, free
    d = np.hypot(*(seen.centres - [2.0, 5.0]).transpose(2, 0, 1))
    assert d[f].min() > 1.0  # none within FRONTIER_MIN: turning will reveal those
    # the far edge of the view cone (4 m out) is frontier; the inside of the cone is not
    assert f[tuple(occ.to_cell(np.array([5.95, 5.0])))] and not f[tuple(occ.to_cell(np.array([4.0, 5.0])))]
    seen.seen[:] = True
    assert not seen.frontier(np.array([2.0, 5.0])).any()  # all seen: nothing left to explore


def test_a_free_cell_just_beyond_a_wall_is_not_seen_by_nearness():
    """Within NEAR the agent learns the blocked cells it would bump into, not the room behind them."""
    walls = box(0, 10, 0, 10) + [[[5.065, 0], [5.065, 10]]]
    occ = Occupancy.build(np.asarray(walls, float), [(0, 10, 0, 10)], np.zeros((0, 3)), 0.2, margin=0.08)
    seen = SeenMap(occ)
    seen.observe(np.array([4.86, 5.0]), math.pi)  # facing away from the wall, 0.2 m from it
    beyond = seen.centres[..., 0] > 5.065
    assert not (seen.seen & occ.free & beyond).any()
    assert (seen.seen & ~occ.free & beyond).any() and seen.seen[tuple(occ.to_cell(np.array([4.7, 5.0])))]


def test_the_object_explorer_keeps_a_frontier_target_it_has_come_near():
    """A target less than FRONTIER_MIN away that still borders the unseen is kept (re-ranking the
    far frontiers each step would swing the explorer between them)."""
    from entl.expert.explore import ExploringObjectExpert

    world = GridWorld(box(0, 10, 0, 10), [(0, 10, 0, 10)], (2.0, 5.0), heading=0.0)
    world.agent.cam_pitch = 0.0
    world.object_category, world.object_xz, world.object_height = np.array([1]), np.array([[9.5, 9.5]]), np.array([0.5])
    e = ExploringObjectExpert(world, 1)
    e(world)
    target = tuple(int(i) for i in world.occupancy.to_cell(np.array([5.95, 5.0])))
    assert e.seen.frontier()[target]
    e.target, e.target_goal = target, None
    world.xz, world.agent.dir = np.array([5.2, 5.0]), math.pi / 2  # 0.75 m from it, looking away
    e(world)
    assert e.seen.frontier()[target] and tuple(int(i) for i in e.target) == target


def test_a_tour_whose_only_reachable_target_is_in_view_ends(monkeypatch):
    # a start from which one target is reachable and already in view, the others beyond a
    # blocked doorway: every pass over the targets takes no step, so the tour must give up
    # (the collector draws another seed) instead of cycling for ever
    import entl.expert.tour as tour
    from entl.envs.house import generate_house
    from entl.envs.world import HouseWorld

    world = HouseWorld(64)
    world.load(generate_house("train", 0))
    n = len(world.object_xz)
    assert n >= 2
    monkeypatch.setattr(tour, "reachable", lambda w, goal: int(goal.instances[0]) == 0)
    monkeypatch.setattr(world, "visible_instances", lambda: np.arange(n) == 0)

    def hung(*_):
        raise TimeoutError("run_tour cycles over targets in view without taking a step")

    signal.signal(signal.SIGALRM, hung)
    signal.alarm(30)
    try:
        assert tour.run_tour(world, np.random.default_rng(0), min_steps=100) is None
    finally:
        signal.alarm(0)
    world.close()


def test_a_tour_stops_only_where_its_last_target_is_in_view():
    # a tour cut short by max_steps ends on the way to a target: a Stop there would label a state
    # that is no goal (and name as target one seen long before)
    from entl.envs.house import generate_house
    from entl.envs.world import STOP, HouseWorld
    from entl.expert.tour import run_tour

    world = HouseWorld(64)
    try:
        world.load(generate_house("train", 3))
        cut = next(ep for seed in range(10)
                   if (ep := run_tour(world, np.random.default_rng(seed), min_steps=1, max_steps=25)) is not None)
        assert len(cut["action"]) == 25 and (cut["action"] != STOP).all()
        full = run_tour(world, np.random.default_rng(0), min_steps=1)  # every target toured
        assert full["action"][-1] == STOP and (full["action"][:-1] != STOP).all()
        assert full["visible"][-1].any() and full["target_instance"][-1] == full["target_order"][-1]
        assert full["target_instance"][-1] == full["target_instance"][-2]  # the leg it ends
    finally:
        world.close()
