"""linmpc: linearized (TS, FS, CT) model predictive control for robot arms, generated as C.

Subpackages: ``linmpc.codegen`` (symbolic models and, from them, C) and ``linmpc.runtime``
(robots, simulation, controllers, studies, the ``linmpc`` command).
"""
from linmpc.codegen.robot import Robot, RobotFileError, available_robots, load_robot

__version__ = "0.1.0"
__all__ = ["Robot", "RobotFileError", "available_robots", "load_robot", "__version__"]
