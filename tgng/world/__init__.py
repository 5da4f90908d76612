"""The simulated world: maze layouts (shipped and generated), sensors, the robot, exploration."""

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
from tgng.world.generate import STYLES, aliased_fraction, generate_layout
from tgng.world.maze import FREE, LAYOUTS, LOCATION_RULES, TELEPORTER, WALL, Maze

__all__ = [
    "DISTANCE_SCALE",
    "FREE",
    "LAYOUTS",
    "LOCATION_RULES",
    "P_TURN",
    "SENSORS",
    "STEP_LENGTH",
    "STYLES",
    "TELEPORTER",
    "WALL",
    "Maze",
    "MazeEnv",
    "Trajectory",
    "aliased_fraction",
    "explore",
    "generate_layout",
    "sensor_dim",
]
