"""The simulator: textured 3-D worlds, a pinhole renderer, simulated vehicles and scenarios.

    from tnr_air.sim import load_scenario, Renderer, PinholeCamera, Pose, Lighting
    sc = load_scenario("default")                 # or a path to a YAML file
    world = sc.build_world()                      # the scene, built around the taught route
    r = Renderer(world, PinholeCamera.from_config(sc.camera))
    img = r.render(Pose(5.0, 0.0, -1.5, 0.0), Lighting(condition="night"))   # RGB uint8

The vehicle backend is tnr_air.vehicles.sim.SimVehicle.
"""

from tnr_air.sim.geometry import PinholeCamera, project
from tnr_air.sim.lighting import Lighting
from tnr_air.sim.pilot import Segment, ideal_path, pilot_commands, pose_along
from tnr_air.sim.render import Renderer
from tnr_air.sim.scenario import Scenario, load_scenario, scenario_from_dict, scenario_names
from tnr_air.sim.scenes import SceneConfig, build_world, straight_path
from tnr_air.sim.vehicle import Dynamics, VehicleModel, WindConfig
from tnr_air.sim.world import Quad, World
from tnr_air.values import Pose

__all__ = ["Dynamics", "Lighting", "PinholeCamera", "Pose", "Quad", "Renderer", "Scenario", "SceneConfig",
           "Segment", "VehicleModel", "WindConfig", "World", "build_world", "ideal_path", "load_scenario",
           "pilot_commands", "pose_along", "project", "scenario_from_dict", "scenario_names", "straight_path"]
