"""Pose to pose (paper Sec. VIII-A, Figs. 6-7): the end effector between the robot file's poses.

The paper moved Baxter's right arm between two end-effector poses (its Fig. 6, shown only as
photographs) and plotted the gripper's distance from the goal position against time (Fig. 7),
for CT-MPC and the Cartesian-position MPC of its reference [2] (here the method ``cartesian``,
codegen/linearization/cartesian_position.py). Here every method moves the arm
from rest at pose 1 to pose 2 and back, against the nonlinear plant; the joint goals come from
inverse kinematics of the poses (position and orientation, damped least squares from the
robot's start configuration, Pinocchio's frame Jacobian), checked by forward kinematics.

The poses are the robot file's ([studies.poses]: an end-effector frame, poses in the base frame,
rpy in degrees, Pinocchio's roll-pitch-yaw; the file says how they were chosen). The arm moves
from each pose to the next and from the last back to the first.

Reported per method and move: the final position and orientation error of the gripper, the time
until it stays within 1 cm of the goal position, and the controller's step time.
"""
from __future__ import annotations

from pathlib import Path

import click
import numpy as np
import pinocchio as pin

from linmpc.codegen.methods import method_names
from linmpc.codegen.robot import Robot

from ..cli_types import POSITIVE, ROBOT, parse_methods, progress, json_option, plot_option, write_outputs
from ..nmpc import BASELINES
from ..plants import PlantChoice
from .steps import check_methods_available, plant_option, run_steps
from .study_settings import Pose, StepTest, pose_settings, robots_with
from .style import METHOD_COLORS, METHOD_LABELS, METHOD_LINESTYLES, pyplot, save_figure


def placement(pose: Pose) -> pin.SE3:
    return pin.SE3(pin.rpy.rpyToMatrix(*np.deg2rad(pose.rpy_deg)), np.array(pose.position_m))


IK_TOLERANCE = 1e-12        # ||log6(pose error)||: position error in m, orientation in rad
IK_DAMPING = 1e-3
IK_MAX_ITERATIONS = 500
FK_TOLERANCE_M = 1e-6       # what an IK solution must reach, checked by forward kinematics
WITHIN_M = 0.01             # "reached": the gripper stays this close to the goal position
DURATION_S = 2.5            # per move


class InverseKinematicsError(ValueError):
    """A pose that damped least squares did not reach within the joint limits."""


def frame_id(robot: Robot, frame: str) -> int:
    model = robot.pinocchio_model
    if not model.existFrame(frame):
        raise ValueError(f"{robot.name} has no frame {frame!r}")
    return model.getFrameId(frame)


def frame_placement(robot: Robot, frame: str, q) -> pin.SE3:
    """The frame's placement in the base frame at q (Pinocchio's forward kinematics)."""
    model = robot.pinocchio_model
    data = model.createData()
    pin.framesForwardKinematics(model, data, np.asarray(q, dtype=float))
    return data.oMf[frame_id(robot, frame)].copy()


def pose_errors(placement: pin.SE3, goal: pin.SE3) -> tuple[float, float]:
    """(position error m, orientation error rad: the angle of the rotation between them)."""
    return (float(np.linalg.norm(placement.translation - goal.translation)),
            float(np.linalg.norm(pin.log3(placement.rotation.T @ goal.rotation))))


def inverse_kinematics(robot: Robot, frame: str, goal: pin.SE3, q_start) -> tuple[np.ndarray, int]:
    """Joint angles that put ``frame`` at ``goal`` (position and orientation): damped least squares
    on the frame's local error log6(oMf^-1 goal), from q_start, each step clamped to the joint
    limits (Pinocchio's inverse-kinematics example). Returns (q, iterations); raises
    InverseKinematicsError when it does not converge."""
    model = robot.pinocchio_model
    data = model.createData()
    fid = frame_id(robot, frame)
    q = np.array(q_start, dtype=float)
    for iteration in range(IK_MAX_ITERATIONS):
        pin.framesForwardKinematics(model, data, q)
        error_placement = data.oMf[fid].actInv(goal)
        error = pin.log6(error_placement).vector
        if np.linalg.norm(error) < IK_TOLERANCE:
            return q, iteration
        jacobian = pin.Jlog6(error_placement.inverse()) @ pin.computeFrameJacobian(
            model, data, q, fid, pin.LOCAL)
        step = jacobian.T @ np.linalg.solve(jacobian @ jacobian.T + IK_DAMPING ** 2 * np.eye(6), error)
        q = np.clip(q + step, robot.q_lower, robot.q_upper)
    position, orientation = pose_errors(frame_placement(robot, frame, q), goal)
    raise InverseKinematicsError(
        f"{robot.name}: inverse kinematics of {frame} did not converge in {IK_MAX_ITERATIONS} "
        f"iterations ({position:.3g} m, {orientation:.3g} rad from the goal)")


def joint_goals(robot: Robot) -> tuple[str, list[dict]]:
    """(frame, per pose: the pose, its joint goal, and the IK's FK residuals), checked."""
    settings = pose_settings(robot)
    if settings is None:
        raise click.UsageError(f"{robot.name}'s robot file defines no poses ([studies.poses]); "
                               f"robots with poses: {', '.join(robots_with('poses')) or 'none'}")
    frame, poses = settings
    out = []
    for pose in poses:
        q, iterations = inverse_kinematics(robot, frame, placement(pose), robot.q_start)
        position, orientation = pose_errors(frame_placement(robot, frame, q), placement(pose))
        if position > FK_TOLERANCE_M or robot.goal_problems(q):
            raise InverseKinematicsError(f"{robot.name}: {pose.name}'s IK solution is {position:.3g} m "
                                         f"off or outside the joint limits")
        out.append({"name": pose.name, "position_m": list(pose.position_m), "rpy_deg": list(pose.rpy_deg),
                    "q_goal_rad": q.tolist(), "ik_iterations": iterations,
                    "ik_position_residual_m": position, "ik_orientation_residual_rad": orientation,
                    "joint_limit_margin_rad": float(np.min(np.minimum(q - robot.q_lower,
                                                                      robot.q_upper - q)))})
    return frame, out


def gripper_errors(robot: Robot, frame: str, q_samples, goal: pin.SE3) -> tuple[np.ndarray, np.ndarray]:
    """Per sample of a run (rows of q): the position (m) and orientation (rad) error from goal."""
    errors = np.array([pose_errors(frame_placement(robot, frame, q), goal) for q in q_samples])
    return errors[:, 0], errors[:, 1]


def time_within(t, distance, threshold: float) -> float:
    """The time after which distance stays below threshold; NaN if it is above it at the end."""
    above = np.flatnonzero(np.asarray(distance) >= threshold)
    if above.size == 0:
        return float(t[0])
    return float("nan") if above[-1] == len(t) - 1 else float(t[above[-1] + 1])


def run_poses(robot: Robot, methods, duration: float = DURATION_S, progress=None,
              plant: PlantChoice = PlantChoice()) -> tuple[dict, dict, dict]:
    """Every method from each pose to the next and from the last to the first, on the ``plant``:
    (JSON result, the error series per move and method, the
    closed-loop runs per method, one per move)."""
    frame, poses = joint_goals(robot)
    goals = [np.array(p["q_goal_rad"]) for p in poses]
    moves = [(a, (a + 1) % len(poses)) for a in range(len(poses))]   # around the cycle and back
    tests = [StepTest(tuple(np.rad2deg(goals[a])), tuple(np.rad2deg(goals[b])),
                      f"{poses[a]['name']} -> {poses[b]['name']}") for a, b in moves]
    runs = run_steps(robot, methods, tests, duration, progress=progress, plant=plant)
    result = {"robot": robot.name, "joint_names": robot.joint_names, "frame": frame, "dt_s": robot.dt,
              "duration_s": duration, **plant.describe(),
              "within_m": WITHIN_M, "poses": poses, "moves": []}
    series = {}
    for index, (a, b) in enumerate(moves):
        goal = placement(pose_settings(robot)[1][b])
        move = {"from": poses[a]["name"], "to": poses[b]["name"], "methods": {}}
        for method in methods:
            run = runs[method][index]
            position, orientation = gripper_errors(robot, frame, run.q, goal)
            series[(index, method)] = (run.t, position, orientation)
            times = 1e3 * run.step_time_s
            move["methods"][method] = {
                **run.implementation,
                "final_position_error_m": float(position[-1]),
                "final_orientation_error_rad": float(orientation[-1]),
                "time_to_within_s": time_within(run.t, position, WITHIN_M),
                "final_joint_error_deg": run.final_error_deg().tolist(),
                "solver_failures": run.failures(), "diverged": run.diverged,
                "step_time_ms": {"median": float(np.median(times)), "p99": float(np.percentile(times, 99)),
                                 "max": float(np.max(times))},
                "t_s": run.t.tolist(), "position_error_m": position.tolist(),
                "orientation_error_rad": orientation.tolist()}
        result["moves"].append(move)
    return result, series, runs


def poses_table(result: dict) -> str:
    """Markdown: per move and method, the final errors, the time to within 1 cm, the step time."""
    within = f"{100 * result['within_m']:g} cm"
    lines = [f"| move | method | backend (solver) | final position error (mm) | final orientation error (deg) "
             f"| time to within {within} (s) | step median (ms) | step p99 (ms) |",
             "|---|---|---|---:|---:|---:|---:|---:|"]
    for move in result["moves"]:
        for method, m in move["methods"].items():
            reach = m["time_to_within_s"]
            lines.append(f"| {move['from']} -> {move['to']} | {METHOD_LABELS[method]} | "
                         f"{m['backend']} ({m['solver']}) | {1e3 * m['final_position_error_m']:.3f} | "
                         f"{np.rad2deg(m['final_orientation_error_rad']):.2f} | "
                         f"{'never' if not np.isfinite(reach) else f'{reach:.3f}'} | "
                         f"{m['step_time_ms']['median']:.2f} | {m['step_time_ms']['p99']:.2f} |")
    return "\n".join(lines)


def poses_description(result: dict) -> str:
    """The poses and their joint goals, as the report states them."""
    parts = []
    for p in result["poses"]:
        parts.append(f"{p['name']}: position {tuple(p['position_m'])} m, rpy {tuple(p['rpy_deg'])} deg; "
                     f"joint goal {np.array2string(np.array(p['q_goal_rad']), precision=3)} rad "
                     f"(IK {p['ik_iterations']} iterations from the start pose, FK residual "
                     f"{p['ik_position_residual_m']:.1e} m and {p['ik_orientation_residual_rad']:.1e} rad, "
                     f"{p['joint_limit_margin_rad']:.2f} rad inside the joint limits)")
    return f"Frame `{result['frame']}` in the base frame. " + "; ".join(parts) + "."


def plot_poses(result: dict, series: dict, path: Path) -> None:
    """Fig. 7: the end effector's distance from its goal position against time, a row per move,
    every method; beside it the orientation error."""
    plt = pyplot()
    moves = result["moves"]
    fig, axes = plt.subplots(len(moves), 2, figsize=(11, 3.2 * len(moves)), sharex=True, squeeze=False)
    for row, move in enumerate(moves):
        for method in move["methods"]:
            t, position, orientation = series[(row, method)]
            style = dict(color=METHOD_COLORS.get(method), ls=METHOD_LINESTYLES.get(method, "-"),
                         label=METHOD_LABELS.get(method, method))
            axes[row, 0].plot(t, 100 * position, **style)
            axes[row, 1].plot(t, np.rad2deg(orientation), **style)
        axes[row, 0].axhline(100 * result["within_m"], color="k", ls=":", lw=0.8)
        axes[row, 0].set_ylabel(f"{move['from']} -> {move['to']}\ndistance from goal (cm)")
        axes[row, 1].set_ylabel("orientation error (deg)")
        for ax in axes[row]:
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    axes[0, 0].set_title(f"{result['robot']}: {result['frame']} position (dotted: 1 cm)", fontsize=9)
    axes[0, 1].set_title("orientation: angle of the rotation to the goal", fontsize=9)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    save_figure(fig, path)


@click.command("poses", short_help="Pose to pose: the end effector between the file's poses, joint goals by IK.")
@click.argument("robot", type=ROBOT)
@click.option("--methods", default="ts,fs,ct,cartesian", show_default=True,
              help="Comma-separated methods: 'cartesian' is the Cartesian-position MPC of the "
                   "paper's reference [2] (robots whose file has [mpc.cartesian]); 'nmpc' the "
                   "nonlinear MPC baseline (not real-time: 0.3-1 s a step at 3 DoF, more at 7).",
              callback=lambda ctx, param, value: parse_methods(value, method_names() + list(BASELINES)))
@click.option("--duration", type=POSITIVE, default=DURATION_S, show_default=True,
              help="Simulated time per move, s.")
@json_option("Write the poses, joint goals, IK residuals and per-method errors here.")
@plot_option("Fig. 7-style PNG: distance from the goal position (and orientation error) against "
             "time, a row per move.")
@plant_option
def poses_command(robot, methods, duration, json_file, plot_file, plant):
    """Pose to pose (Sec. VIII-A, Figs. 6-7): the end effector between the poses of the robot
    file's [studies.poses], joint goals by IK."""
    check_methods_available(robot, methods)
    result, series, _ = run_poses(robot, methods, duration, progress, plant=plant)
    click.echo(poses_description(result))
    click.echo("")
    click.echo(poses_table(result))
    write_outputs(result, json_file, plot_file,
                  lambda path: plot_poses(result, series, path))
