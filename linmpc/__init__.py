"""linmpc: linearized (TS, FS, CT) model predictive control for robot arms, generated as C.

Subpackages: ``linmpc.codegen`` (symbolic models and, from them, C) and ``linmpc.runtime``
(robots, simulation, controllers, studies, the ``linmpc`` command).
"""
from linmpc.codegen.robot import Robot, load_robot
from linmpc.codegen.robot_file import RobotFileError, available_robots
from linmpc.runtime.plant import Plant

__version__ = "0.1.0"
__all__ = ["Controller", "Plant", "Robot", "RobotFileError", "StepResult", "available_robots",
           "load_robot", "__version__"]


def __getattr__(name):
    # on first use: the controller module imports the Python oracle's CasADi and OSQP, which a
    # program that only loads a generated folder (linmpc.runtime.compiled) does without
    if name in ("Controller", "StepResult"):
        from linmpc.runtime import controller
        return getattr(controller, name)
    raise AttributeError(f"module 'linmpc' has no attribute {name!r}")
