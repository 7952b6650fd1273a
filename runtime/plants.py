"""The plants a closed loop can run against, by the name the command line and the JSON use:
linmpc's RK4 of the robot's own model (plant.py) or MuJoCo's reading of its URDF
(mujoco_plant.py)."""
from __future__ import annotations

from linmpc.codegen.robot import Robot

from .mujoco_plant import MujocoPlant
from .plant import Plant, SimulatedPlant

PLANTS = {Plant.name: Plant, MujocoPlant.name: MujocoPlant}
DEFAULT_PLANT = Plant.name


def make_plant(kind: str, robot: Robot, substeps: int | None = None,
               real_limits: bool = False) -> SimulatedPlant:
    if kind not in PLANTS:
        raise ValueError(f"no plant {kind!r}; the plants are {', '.join(PLANTS)}")
    return PLANTS[kind](robot, substeps=substeps, real_limits=real_limits)
