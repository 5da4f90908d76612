"""The maze world in the style of Gymnasium's ``Env``, and the random explorer."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numba
import numpy as np
from numpy.typing import ArrayLike

from tgng.world import _kernels
from tgng.world.maze import FREE, Maze

__all__ = [
    "SENSORS",
    "STEP_LENGTH",
    "P_TURN",
    "DISTANCE_SCALE",
    "MazeEnv",
    "Trajectory",
    "clip_motor",
    "explore",
]

#: Sensor kinds: absolute position, or eight wall distances.
SENSORS = ("xy", "distance")
#: Default step length of the explorer, in blocks (see :func:`explore`).
STEP_LENGTH = 0.5
#: Probability of a change of heading per exploration step (the paper's p = .2).
P_TURN = 0.2
#: Distance-sensor units per block: a ray reading of 10 is one block.
DISTANCE_SCALE = 10.0


@numba.njit(cache=True)
def clip_motor(motor: np.ndarray, max_step: float) -> float:
    """Shorten ``motor`` in place to at most ``max_step`` (Euclidean); return its length.

    The world's step limit, in one place: :meth:`MazeEnv.step` and the compiled
    closed loop of :mod:`tgng.evaluation` both call it.
    """
    s = 0.0
    for k in range(motor.shape[0]):
        s += motor[k] * motor[k]
    norm = math.sqrt(s)
    if norm > max_step:
        for k in range(motor.shape[0]):
            motor[k] *= max_step / norm
        return max_step
    return norm


def _sensor_code(sensor: str) -> int:
    if sensor not in SENSORS:
        raise ValueError(f"sensor must be one of {SENSORS}, got {sensor!r}")
    return SENSORS.index(sensor)


def sensor_dim(sensor: str) -> int:
    """Number of sensor values: 2 for ``"xy"``, 8 for ``"distance"``."""
    return 2 if _sensor_code(sensor) == 0 else _kernels.N_RAYS


def _as_maze(maze: Maze | str | Path) -> Maze:
    return maze if isinstance(maze, Maze) else Maze.load(maze)


class MazeEnv:
    """A point robot in a maze of blocks, sensing position or wall distances.

    Description
        The robot moves continuously through a :class:`~tgng.world.maze.Maze`.
        Walls cannot be entered (a move into one slides along it); entering a
        teleporter block puts the robot at the centre of the open-side block of its
        counterpart.
    Observation
        ``"xy"``: ``(x, y)`` in blocks (a block is 1 unit wide, y up).
        ``"distance"``: the distances to the nearest non-free block along eight
        rays at 0, 45, ..., 315 degrees counter-clockwise from +x (a compass, not
        the robot's heading), in units of ``1 / distance_scale`` blocks (by
        default tenths of a block). Independent Gaussian noise of standard
        deviation ``noise`` (sensor units) is added to every value.
    Action
        A motor vector ``(dx, dy)`` in blocks; it is shortened to at most
        ``max_step`` so a step can never jump a wall.
    Start
        The centre of a uniformly random free block, or ``options["position"]``.
    End
        Never: the world has no goal of its own (``terminated`` and ``truncated``
        are always False); goals belong to the controller.

    Arguments
    ---------
    maze : Maze, str or Path
        The maze, a shipped layout name or a layout file.
    sensor : {"xy", "distance"}
    noise : float, default 0.0
        Standard deviation of the Gaussian sensor noise, in sensor units.
    max_step : float, default ``STEP_LENGTH``
        Longest move, in blocks.
    distance_scale : float, default ``DISTANCE_SCALE``
        Distance-sensor units per block.

    Examples
    --------
    >>> env = MazeEnv("empty", sensor="xy")
    >>> obs, info = env.reset(seed=0, options={"position": (1.5, 1.5)})
    >>> obs
    array([1.5, 1.5])
    >>> obs, reward, terminated, truncated, info = env.step([0.25, 0.0])
    >>> obs
    array([1.75, 1.5 ])
    """

    def __init__(
        self,
        maze: Maze | str | Path = "teleport",
        *,
        sensor: str = "xy",
        noise: float = 0.0,
        max_step: float = STEP_LENGTH,
        distance_scale: float = DISTANCE_SCALE,
    ) -> None:
        self.maze = _as_maze(maze)
        self.sensor = sensor
        self._sensor = _sensor_code(sensor)
        if not (noise >= 0 and math.isfinite(noise)):
            raise ValueError(f"noise must be a finite number >= 0, got {noise!r}")
        if not max_step > 0:
            raise ValueError(f"max_step must be > 0, got {max_step!r}")
        self.noise = float(noise)
        self.max_step = float(max_step)
        self.distance_scale = float(distance_scale)
        self.observation_dim = sensor_dim(sensor)
        self._rng = np.random.default_rng()
        self._pos = np.full(2, np.nan)

    @property
    def position(self) -> np.ndarray:
        """The robot's true ``(x, y)`` (a copy)."""
        return self._pos.copy()

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode; returns ``(observation, info)``."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        if options and options.get("position") is not None:
            pos = np.asarray(options["position"], dtype=float)
            if pos.shape != (2,) or self.maze.grid[self.maze.block_of(*pos)] != FREE:
                raise ValueError(f"start position {options['position']!r} is not in a free block")
        else:
            blocks = self.maze.free_blocks()
            pos = self.maze.block_center(*blocks[self._rng.integers(len(blocks))])
        self._pos = pos.copy()
        return self._observe(), {"position": self.position}

    def step(self, motor: ArrayLike) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Move by ``motor``; returns ``(obs, reward, terminated, truncated, info)``, ``info``
        holding ``position``, ``teleported`` and ``blocked`` (a wall took some or all of the
        motor: the robot slid along it or did not move)."""
        if not math.isfinite(self._pos[0]):
            raise RuntimeError("call reset() before step()")
        motor = np.array(motor, dtype=float)  # a copy: clip_motor shortens it in place
        if motor.shape != (2,) or not np.all(np.isfinite(motor)):
            raise ValueError(f"motor must be 2 finite numbers, got {motor!r}")
        clip_motor(motor, self.max_step)
        new = np.empty(2)
        done = _kernels.move(self.maze.grid, self.maze.exits, self._pos, motor, new)
        self._pos = new
        # blocked: the wall took some or all of the motor (a slide, or no move at all), as a
        # bumper would tell the robot
        info = {"position": self.position, "teleported": bool(done & _kernels.TELEPORTED),
                "blocked": bool(done & _kernels.BLOCKED)}
        return self._observe(), 0.0, False, False, info

    def observe(self, position: ArrayLike) -> np.ndarray:
        """The noiseless reading at any ``position``."""
        out = np.empty(self.observation_dim)
        _kernels.sense(self.maze.grid, np.asarray(position, dtype=float), self._sensor,
                       self.distance_scale, out)
        return out

    def _observe(self) -> np.ndarray:
        obs = self.observe(self._pos)
        if self.noise > 0:
            obs += self.noise * self._rng.standard_normal(obs.shape)
        return obs


@dataclass(frozen=True)
class Trajectory:
    """A stretch of random exploration.

    Attributes
    ----------
    sensors : ndarray, shape (n, d)
        The (noisy) reading after each step.
    motors : ndarray, shape (n, 2)
        The motor vector executed to arrive at each reading (on a failed move, the
        one tried: the robot stayed where it was).
    resets : ndarray of bool, shape (n,)
        True where an episode starts (only row 0 of a fresh exploration).
    positions : ndarray, shape (n, 2)
        The true position after each step.
    failed : ndarray of bool, shape (n,)
        True on a failed move (``explore(..., failed_moves=True)``): the step was tried
        into a wall and the robot stayed.
    """

    sensors: np.ndarray
    motors: np.ndarray
    resets: np.ndarray
    positions: np.ndarray
    failed: np.ndarray


def explore(
    maze: Maze | str | Path,
    n_steps: int,
    *,
    sensor: str = "xy",
    noise: float = 0.0,
    step_length: float = STEP_LENGTH,
    p: float = P_TURN,
    distance_scale: float = DISTANCE_SCALE,
    seed: int | np.random.Generator | None = None,
    start: ArrayLike | None = None,
    failed_moves: bool = False,
) -> Trajectory:
    """Explore a maze at random, as the paper's robot does (section III).

    The robot starts at the centre of a random free block with a random heading.
    Each step it turns to a uniformly random heading with probability ``p``, and
    redraws the heading while the step would end in a wall (it never enters a
    wall); then it moves ``step_length`` blocks. Row 0 of the result is the
    starting reading (``resets[0]`` is True, its motor is zero). With
    ``failed_moves`` each step tried into a wall is a row too.

    Parameters
    ----------
    maze : Maze, str or Path
    n_steps : int
        Number of readings (the start plus ``n_steps - 1`` moves).
    sensor : {"xy", "distance"}
    noise : float
        Standard deviation of Gaussian sensor noise, sensor units.
    step_length : float
        Length of every step, blocks. With the default 0.5, random exploration
        visits every free block of the shipped ``maze`` within a median of
        12,984 steps (20 seeds; 7,306 in ``teleport``, 5,704 in ``empty``), the
        range of the paper's footnote 3 (``benchmarks/exploration_coverage.py``).
    p : float
        Probability of a change of heading per step.
    distance_scale : float
        Distance-sensor units per block.
    seed : int, Generator or None
        The only source of randomness: the same seed gives the same trajectory.
    start : array-like of shape (2,), optional
        Start here, a position in a free block (say where an earlier exploration ended,
        in a maze that has since changed), instead of at a random block's centre.
    failed_moves : bool
        Stream the robot's failed moves too: a step that would end in a wall is tried,
        and is a row of its own (the motor tried, the reading where the robot stood),
        after which the heading is redrawn, as a robot that finds a wall by bumping into
        it (it stops there; :meth:`MazeEnv.step` slides along the wall instead). The
        paper's robot (False, the default) redraws such a heading without a row.

    Returns
    -------
    Trajectory

    Raises
    ------
    ValueError
        On a bad ``n_steps``, ``p`` or ``step_length``, or a ``start`` outside the free
        blocks.
    RuntimeError
        If the robot is boxed in: 10,000 headings in a row end in a wall (with
        ``failed_moves``, 10,000 failed rows in a row).
    """
    if n_steps < 1:
        raise ValueError(f"n_steps must be >= 1, got {n_steps!r}")
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"p must be in [0, 1], got {p!r}")
    if not 0.0 < step_length < 1.0:
        raise ValueError(f"step_length must be in (0, 1) blocks, got {step_length!r}")
    maze = _as_maze(maze)
    code = _sensor_code(sensor)
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    if start is None:
        blocks = maze.free_blocks()
        pos = maze.block_center(*blocks[rng.integers(len(blocks))])
    else:
        pos = np.array(start, dtype=np.float64)
        if pos.shape != (2,) or not np.all(np.isfinite(pos)) \
                or not (0 <= pos[1] < maze.shape[0] and 0 <= pos[0] < maze.shape[1]) \
                or maze.grid[maze.block_of(*pos)] != FREE:
            raise ValueError(f"start {start!r} is not a position in a free block")
    heading = rng.uniform(0.0, 2.0 * math.pi)
    d = sensor_dim(sensor)
    sensors = np.empty((n_steps, d))
    motors = np.zeros((n_steps, 2))
    positions = np.empty((n_steps, 2))
    positions[0] = pos
    _kernels.sense(maze.grid, pos, code, distance_scale, sensors[0])
    if noise > 0:
        sensors[0] += noise * rng.standard_normal(d)
    failed = np.zeros(n_steps, dtype=bool)
    _kernels.explore_kernel(maze.grid, maze.exits, pos, heading, step_length, p, code,
                            distance_scale, noise, rng, bool(failed_moves), sensors[1:],
                            motors[1:], positions[1:], failed[1:])
    resets = np.zeros(n_steps, dtype=bool)
    resets[0] = True
    return Trajectory(sensors=sensors, motors=motors, resets=resets, positions=positions,
                      failed=failed)
