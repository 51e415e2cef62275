"""Visibility: in view, within 1.5 m, and a wall between agent and object hides it."""

import numpy as np

from entl.envs.visibility import visible_instances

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
