"""The simulated world: maze layouts, sensors, the robot, and random exploration."""

from tgng.world.env import (
    DISTANCE_SCALE,
    P_TURN,
    SENSORS,
    STEP_LENGTH,
    MazeEnv,
    Trajectory,
    explore,
    sensor_dim,
)
from tgng.world.maze import FREE, LAYOUTS, TELEPORTER, WALL, Maze

__all__ = [
    "DISTANCE_SCALE",
    "FREE",
    "LAYOUTS",
    "P_TURN",
    "SENSORS",
    "STEP_LENGTH",
    "TELEPORTER",
    "WALL",
    "Maze",
    "MazeEnv",
    "Trajectory",
    "explore",
    "sensor_dim",
]
