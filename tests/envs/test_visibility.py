"""Visibility: in view, within 1.5 m, and a wall between agent and object hides it."""

import numpy as np

from entl.envs.visibility import GOAL_RADIUS, visible_instances

CAM_H, FOV = 0.75, 60.0


def vis(obj_xz, walls=None, heading=0.0, pitch=0.0):
    walls = np.zeros((0, 2, 2)) if walls is None else np.asarray(walls, float)
    return visible_instances(np.array([0.0, 0.0]), heading, pitch, CAM_H, FOV,
                             np.array(obj_xz, float), np.full(len(obj_xz), 0.5), walls)


def test_in_front_near_is_visible_behind_or_far_is_not():
    assert vis([[0.3, 0.0]]).tolist() == [False]        # so close it is below the view
    # MiniWorld forward at dir=0 is +x
    assert vis([[1.2, 0.0]]).tolist() == [True]
    assert vis([[-1.2, 0.0]]).tolist() == [False]       # behind
    assert vis([[1.6, 0.0]]).tolist() == [False]        # beyond 1.5 m
    assert vis([[0.5, 1.0]]).tolist() == [False]        # 63° to the side: outside the 60° view


def test_wall_between_hides_object():
    wall = [[[0.6, -1.0], [0.6, 1.0]]]
    assert vis([[1.2, 0.0]], walls=wall).tolist() == [False]
    assert vis([[1.2, 0.0]], walls=[[[0.6, 0.5], [0.6, 1.0]]]).tolist() == [True]  # wall beside the ray


def test_looking_up_loses_floor_objects():
    assert vis([[1.2, 0.0]], pitch=30.0).tolist() == [False]
    assert vis([[1.2, 0.0]], pitch=-30.0).tolist() == [True]


def test_turning_towards_makes_visible():
    assert vis([[0.0, -1.2]]).tolist() == [False]                     # 90° to the left at dir=0
    assert vis([[0.0, -1.2]], heading=np.pi / 2).tolist() == [True]   # dir=90°: forward = -z
    assert vis([[0.0, 1.2]], heading=-np.pi / 2).tolist() == [True]   # dir=-90°: forward = +z


def test_the_visible_mask_agrees_with_the_rendered_pixels():
    """Against the renderer: from poses near an object and facing it, an instance the mask calls
    visible changes the frame when it is taken out of the scene, and one it calls hidden at 0.75 m
    or more (behind a wall) changes no pixel. Nearer than that, the mask misses an object seen only
    at the bottom edge of the view (its height is judged at its centre's distance)."""
    from entl.envs.house import generate_house
    from entl.envs.world import HouseWorld

    world, rng = HouseWorld(64), np.random.default_rng(0)
    seen, hidden = [], []
    for house in range(3):
        world.load(generate_house("val", house))
        occ = world.occupancy
        pts = occ.cell_center(np.argwhere(occ.free))
        for i, ent in enumerate(world.objects):
            dist = np.hypot(*(pts - world.object_xz[i]).T)
            near = np.flatnonzero((dist > 0.5) & (dist < GOAL_RADIUS))
            poses = []
            for j in rng.choice(near, size=min(6, len(near)), replace=False):
                dx, dz = world.object_xz[i] - pts[j]
                poses.append((*pts[j], np.arctan2(-dz, dx) + rng.uniform(-0.3, 0.3), dist[j]))
            frames, mask = [], []
            for x, z, heading, _ in poses:
                world.set_agent(x, z, heading)
                frames.append(world.render_rgb().astype(int))
                mask.append(world.visible_instances()[i])
            pos = ent.pos.copy()
            ent.pos = pos - np.array([0.0, 50.0, 0.0])  # under the floor, out of every view
            world._render_static()
            for (x, z, heading, d), frame, visible in zip(poses, frames, mask):
                world.set_agent(x, z, heading)
                changed = int((np.abs(world.render_rgb().astype(int) - frame).sum(-1) > 0).sum())
                if visible:
                    seen.append(changed)
                elif d >= 0.75:
                    hidden.append(changed)
            ent.pos = pos
            world._render_static()
    world.close()
    assert len(seen) > 50 and len(hidden) >= 5
    assert min(seen) > 0  # every instance called visible is drawn in the frame
    assert max(hidden) == 0
