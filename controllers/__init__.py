"""PD position controllers for the AR.Drone 2.0: design with python-control, and the runtime.

Design (no simulator needed)::

    from controllers import design_scenario
    d = design_scenario(scenario)            # specs in [controller.spec_xy|spec_z|spec_yaw]
    d.axes["xy"].gains.kp, d.predicted()["xy"]["settling_s"], d.overrides()

Runtime (all drones at once)::

    from controllers import PositionController
    ctl = PositionController.from_scenario(scenario, n_drones=2)
    cmd = ctl.command(t, position, velocity, yaw, yaw_rate, waypoint, yaw_ref)
    world.send_command(cmd)   # (n, 4) in [-1, 1]: (left, forward, climb, yaw rate)

Only :mod:`scenarios` is imported from the project (never pybullet or testbed).
"""

from controllers.analysis import Prediction, predict
from controllers.design import (
    AxisDesign,
    Design,
    InfeasibleSpecError,
    design_axis,
    design_scenario,
    discrete_plants,
    place_pd,
    zeta_from_overshoot,
)
from controllers.loop import Gains, closed_loop, loop_transfer
from controllers.plant import AxisPlant, DiscretePlant, axis_plants, discretise, loop_latency_s
from controllers.runtime import PDGains, PositionController, to_cmd_vel

__all__ = [
    "AxisDesign",
    "AxisPlant",
    "Design",
    "DiscretePlant",
    "Gains",
    "InfeasibleSpecError",
    "PDGains",
    "PositionController",
    "Prediction",
    "axis_plants",
    "closed_loop",
    "design_axis",
    "design_scenario",
    "discrete_plants",
    "discretise",
    "loop_latency_s",
    "loop_transfer",
    "place_pd",
    "predict",
    "to_cmd_vel",
    "zeta_from_overshoot",
]
