"""Compiled inner loops of the simulator (numba): moving, sensing, exploring.

Everything here works on plain arrays so that one implementation serves the
step-by-step :class:`~tgng.world.env.MazeEnv` and the bulk :func:`explore`.
Grid conventions are those of :mod:`tgng.world.maze` (row 0 on top, y up).
"""

from __future__ import annotations

import math

import numba
import numpy as np

FREE = 0
WALL = 1
TELEPORTER = 2

N_RAYS = 8
_RAY_DX = np.array([math.cos(k * math.pi / 4) for k in range(N_RAYS)])
_RAY_DY = np.array([math.sin(k * math.pi / 4) for k in range(N_RAYS)])


@numba.njit(cache=True, inline="always")
def block_at(grid, x, y):
    """The block value at position (x, y); outside the grid counts as wall."""
    H, W = grid.shape
    c = math.floor(x)
    r = H - 1 - math.floor(y)
    if r < 0 or r >= H or c < 0 or c >= W:
        return WALL
    return grid[r, c]


#: What :func:`move` did, as bits: the agent went through a teleporter; a wall took some or
#: all of the motor (it slid along the wall, or did not move). 0: the whole motor, no teleport.
TELEPORTED, BLOCKED = 1, 2


@numba.njit(cache=True)
def move(grid, exits, pos, motor, out):
    """Move from ``pos`` by ``motor`` into ``out``; returns the bits TELEPORTED and BLOCKED.

    A destination in a free block is taken as is; in a teleporter block the agent
    lands at that teleporter's exit; in a wall the move slides along the wall
    (the x-only move, else the y-only move, else no move).
    """
    candidates = ((motor[0], motor[1]), (motor[0], 0.0), (0.0, motor[1]))
    for k in range(3):
        tx = pos[0] + candidates[k][0]
        ty = pos[1] + candidates[k][1]
        b = block_at(grid, tx, ty)
        blocked = BLOCKED if k > 0 else 0
        if b == FREE:
            out[0] = tx
            out[1] = ty
            return blocked
        if b == TELEPORTER:
            H = grid.shape[0]
            r = H - 1 - math.floor(ty)
            c = math.floor(tx)
            out[0] = exits[r, c, 0]
            out[1] = exits[r, c, 1]
            return TELEPORTED | blocked
    out[0] = pos[0]
    out[1] = pos[1]
    return BLOCKED


@numba.njit(cache=True)
def ray_distance(grid, x, y, dx, dy):
    """Distance from (x, y) along unit direction (dx, dy) to the first non-free block.

    Exact grid traversal (Amanatides & Woo): walls and teleporters stop a ray.
    """
    H = grid.shape[0]
    c = math.floor(x)
    r_up = math.floor(y)  # row index counted from the bottom
    step_c = 1 if dx > 0 else -1
    step_r = 1 if dy > 0 else -1
    inf = np.inf
    if dx != 0.0:
        t_max_c = ((c + 1 if step_c > 0 else c) - x) / dx
        t_delta_c = abs(1.0 / dx)
    else:
        t_max_c = inf
        t_delta_c = inf
    if dy != 0.0:
        t_max_r = ((r_up + 1 if step_r > 0 else r_up) - y) / dy
        t_delta_r = abs(1.0 / dy)
    else:
        t_max_r = inf
        t_delta_r = inf
    while True:
        if t_max_c < t_max_r:
            t = t_max_c
            t_max_c += t_delta_c
            c += step_c
        else:
            t = t_max_r
            t_max_r += t_delta_r
            r_up += step_r
        row = H - 1 - r_up
        if row < 0 or row >= H or c < 0 or c >= grid.shape[1] or grid[row, c] != FREE:
            return t


@numba.njit(cache=True)
def sense(grid, pos, sensor, scale, out):
    """Write the noiseless reading at ``pos`` into ``out``.

    ``sensor`` 0 is (x, y); 1 is the eight wall distances (rays at k * 45 degrees
    counter-clockwise from +x), each multiplied by ``scale``.
    """
    if sensor == 0:
        out[0] = pos[0]
        out[1] = pos[1]
    else:
        for k in range(N_RAYS):
            out[k] = scale * ray_distance(grid, pos[0], pos[1], _RAY_DX[k], _RAY_DY[k])


@numba.njit(cache=True)
def explore_kernel(grid, exits, pos, heading, step_length, p, sensor, scale, noise, rng,
                   failed_moves, sensors, motors, positions, failed):
    """Random exploration (section III): fill ``sensors``, ``motors``, ``positions``.

    Each step the heading changes to a uniformly random angle with probability
    ``p``; a heading whose step would end in a wall is redrawn until it does not.
    The step of length ``step_length`` is then taken (through a teleporter if it
    ends in one). ``motors[t]`` is the step that led to ``positions[t]``. With
    ``failed_moves``, a step that would end in a wall is tried: it is a row of its own
    (the motor tried, the robot where it stood, ``failed[t]`` True), and the heading is
    then redrawn.
    Returns the final heading; ``pos`` is updated in place.
    """
    n = sensors.shape[0]
    d = sensors.shape[1]
    new = np.empty(2)
    tries = 0
    for t in range(n):
        if rng.random() < p:
            heading = rng.uniform(0.0, 2.0 * math.pi)
        if not failed_moves:
            tries = 0
        while True:
            mx = step_length * math.cos(heading)
            my = step_length * math.sin(heading)
            if block_at(grid, pos[0] + mx, pos[1] + my) != WALL:
                tries = 0
                break
            heading = rng.uniform(0.0, 2.0 * math.pi)
            tries += 1
            if tries > 10000:
                raise RuntimeError("explorer is boxed in: every heading ends in a wall")
            if failed_moves:
                break
        motors[t, 0] = mx
        motors[t, 1] = my
        failed[t] = tries > 0
        if tries == 0:  # the step is taken
            move(grid, exits, pos, motors[t], new)
            pos[0] = new[0]
            pos[1] = new[1]
        positions[t, 0] = pos[0]
        positions[t, 1] = pos[1]
        sense(grid, pos, sensor, scale, sensors[t])
        if noise > 0.0:
            for k in range(d):
                sensors[t, k] += noise * rng.standard_normal()
    return heading
