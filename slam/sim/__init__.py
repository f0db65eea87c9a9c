"""The built-in LiDAR simulator: procedural worlds around routes, raycast with Open3D, written as KITTI.

World families (``slam.sim.families``): ``"town"`` is the training family (the default), ``"heldout"`` is for
evaluation only and must never be used for training or tuning.
"""

from slam.sim.families import WORLD_FAMILIES, make_world
from slam.sim.heldout import HeldoutWorld
from slam.sim.routes import Route, load_route
from slam.sim.sensors import SENSORS, SensorProfile, get_sensor
from slam.sim.simulate import DriveSimulator, simulate_drive
from slam.sim.world import StreetWorld, World

__all__ = ["DriveSimulator", "HeldoutWorld", "Route", "SENSORS", "SensorProfile", "StreetWorld", "WORLD_FAMILIES",
           "World", "get_sensor", "load_route", "make_world", "simulate_drive"]  # fmt: skip
