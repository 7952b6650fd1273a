"""The plants a closed loop can run against, by the name the command line and the JSON use:
linmpc's RK4 of the robot's own model (plant.py) or MuJoCo's reading of its URDF
(mujoco_plant.py); and ``PlantChoice``, which of them a study runs, with what it adds to the
model (the real limits, a plant's own options), as one value a task can carry."""
from __future__ import annotations

from dataclasses import dataclass

from linmpc.codegen.robot import Robot

from .mujoco_plant import MujocoPlant
from .plant import Plant, PlantOptionError, SimulatedPlant

PLANTS = {Plant.name: Plant, MujocoPlant.name: MujocoPlant}
DEFAULT_PLANT = Plant.name


@dataclass(frozen=True)
class PlantChoice:
    """Which plant (``kind``, a name of PLANTS), with the arm's real limits (the effort clamp and
    the URDF damping, on every plant) and the plant's own ``options`` (its OPTIONS)."""

    kind: str = DEFAULT_PLANT
    real_limits: bool = False
    options: tuple[str, ...] = ()

    def __post_init__(self):
        if self.kind not in PLANTS:
            raise PlantOptionError(f"no plant {self.kind!r}; the plants are {', '.join(PLANTS)}")
        object.__setattr__(self, "options", PLANTS[self.kind].checked_options(self.options))

    def make(self, robot: Robot, substeps: int | None = None) -> SimulatedPlant:
        return PLANTS[self.kind](robot, substeps=substeps, real_limits=self.real_limits,
                                 options=self.options)

    def describe(self) -> dict:
        """The JSON's record of the plant."""
        return {"plant": self.kind, "plant_real_limits": self.real_limits,
                "plant_options": list(self.options)}

    @property
    def label(self) -> str:
        """``mujoco plant with the real limits, friction, contacts``."""
        extras = (["the real limits"] if self.real_limits else []) + list(self.options)
        return f"{self.kind} plant" + (f" with {', '.join(extras)}" if extras else "")

