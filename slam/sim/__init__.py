"""The built-in LiDAR simulator: procedural worlds around routes, raycast with Open3D, written as KITTI."""

from slam.sim.routes import Route, load_route
from slam.sim.sensors import SENSORS, SensorProfile, get_sensor
from slam.sim.simulate import DriveSimulator, simulate_drive
from slam.sim.world import World

__all__ = ["DriveSimulator", "Route", "SENSORS", "SensorProfile", "World", "get_sensor", "load_route", "simulate_drive"]
