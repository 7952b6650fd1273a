"""Open-loop step responses of the nonlinear plant (no controller): the arm's own dynamics."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .plant import Plant
from .studies.style import pyplot, save_figure
from linmpc.codegen.robot import Robot


def step_response(robot: Robot, step_deg: float, duration: float) -> dict:
    """From rest at the start pose, hold a stepped input for ``duration`` seconds.

    Impedance robots get qdes = q_start + step on every joint; pneumatic robots get the input
    that holds q_start + step at rest, so both show the underdamped approach to a new pose.
    """
    x0, _ = robot.equilibrium()
    target = robot.q_start + np.deg2rad(step_deg)
    _, u = robot.equilibrium(np.clip(target, robot.q_lower, robot.q_upper))
    plant = Plant(robot)
    steps = int(round(duration / robot.dt))
    states = plant.simulate(x0, np.tile(u, (steps, 1)))
    n = robot.n_joints
    return {"t": np.arange(steps + 1) * robot.dt, "q": states[:, n:2 * n], "qd": states[:, :n],
            "u": u, "target": target}


def step_response_json(robot: Robot, result: dict) -> dict:
    """The response as JSON, units in the keys."""
    from .studies.output import input_key
    return {"robot": robot.name, "dt_s": robot.dt, "joint_names": robot.joint_names,
            "t_s": result["t"], "q_rad": result["q"], "qd_rad_per_s": result["qd"],
            input_key(robot): result["u"], "target_rad": result["target"]}


def plot_step_response(robot: Robot, result: dict, path: Path) -> None:
    plt = pyplot()
    n = robot.n_joints
    fig, axes = plt.subplots(n, 1, figsize=(7, 1.9 * n), sharex=True, squeeze=False)
    for i, ax in enumerate(axes[:, 0]):
        ax.plot(result["t"], np.rad2deg(result["q"][:, i]), "k", label="q (plant)")
        ax.axhline(np.rad2deg(result["target"][i]), color="g", ls="--", label="target")
        ax.set_ylabel(f"{robot.joint_names[i]}\n(deg)")
    axes[0, 0].legend(loc="best", fontsize=8)
    axes[0, 0].set_title(f"{robot.name}: open-loop step response, input held constant")
    axes[-1, 0].set_xlabel("time (s)")
    save_figure(fig, path)
