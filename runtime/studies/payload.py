"""Payload pick-up, the paper's future work: mid-run the arm takes a payload on its last link.

One run per method and model: the arm steps to goal A, picks up the payload there (the plant's
last link gains ``payload_mass`` at ``payload_com``, in the last joint's frame), then steps to
goal B. The controller's model is

- ``nominal``: the payload ignored;
- ``told``: the payload given to the controller at the pick-up (its run-time parameters);
- ``estimated``: the payload mass estimated on line from the model's one-step prediction error
  (the centre of mass taken as known, at the gripper), by recursive least squares with a
  forgetting factor, and set in the controller every step.

The estimator: with y_k = x_{k+1} - F(x_k, u_k; m_k) the one-step prediction error of the plant
model F at the estimate m_k, and phi_k = dF/dm (central differences through the same model),
y_k ~ phi_k (m - m_k); then S_k = lambda S_{k-1} + phi_k' phi_k and
m_{k+1} = m_k + phi_k' y_k / S_k, clipped to the mass range the controller accepts.

Every closed loop runs the compiled C controller, the payload through its run-time parameters.
Gravity: Baxter's own controller compensates gravity (the model's and the plant's), so there the
payload changes only the inertia; on Nightcrawler it also adds its weight, which the nominal
model does not hold.
"""
from __future__ import annotations

from dataclasses import astuple, dataclass

import click
import numpy as np

from linmpc.codegen.robot import Robot

from ..cli_types import ROBOT, methods_option, progress, json_option, plot_option, write_outputs
from ..controller import Controller
from ..plant import Plant
from ..plants import PlantChoice
from .metrics import REACHED_DEG, WINDOW_S, max_error_over_last
from .steps import observer_option, plant_option
from .study_settings import payload_settings
from .style import METHOD_COLORS, METHOD_LABELS, pyplot, save_figure

MODELS = ("nominal", "told", "estimated")
# The payload, its position, the goals and the times: the robot file's [studies.payload]
# (study_settings.py), else a 1 kg object 5 cm along the last joint's z axis.
FORGETTING = 0.995
FD_STEP_KG = 1e-3
SETTLED_FRACTION = 0.1


@dataclass(frozen=True)
class PayloadRun:
    method: str
    model: str
    t: np.ndarray              # (K+1,) s
    q: np.ndarray              # (K+1, n) rad
    q_goal: np.ndarray         # (K,) goals, one row per step
    mass_estimate: np.ndarray  # (K,) kg the controller's model held at each step
    pick_step: int
    ok: np.ndarray             # (K,) solver solved
    implementation: dict


def _plant_model(robot: Robot, mass: float, com, substeps: int | None = None) -> Plant:
    return Plant(robot.with_changes(payload_mass=mass, payload_com=com), substeps)


def run_payload(robot: Robot, method: str, model: str, progress=None,
                plant: PlantChoice = PlantChoice(), observer_gain: float = 0.0) -> PayloadRun:
    """One method through the pick-up on the ``plant`` (the mass estimator's candidate models
    stay linmpc's, as the controller's model is), offset-free with ``observer_gain`` > 0."""
    mass, com, a_deg, b_deg, before_s, after_s = astuple(payload_settings(robot))
    if model not in MODELS:
        raise ValueError(f"model must be one of {', '.join(MODELS)}, got {model!r}")
    com = np.asarray(com, dtype=float)
    goal_a = np.clip(robot.q_start + np.deg2rad(a_deg), robot.q_lower, robot.q_upper)
    goal_b = np.clip(goal_a + np.deg2rad(b_deg), robot.q_lower, robot.q_upper)
    plain = plant.make(robot)          # first: a plant that cannot be is said before any build
    loaded = plant.make(robot.with_changes(payload_mass=mass, payload_com=com))
    controller = Controller(robot, method)
    controller.set_params(payload_com=com, disturbance_observer_gain=observer_gain)
    # set_params takes the robot file's values for what it is not given: the payload's place, the
    # observer's gain and its estimate go with every change of the mass
    pick = int(round(before_s / robot.dt))
    steps = pick + int(round(after_s / robot.dt))
    x, _ = robot.equilibrium()
    states, goals, estimates, oks = [x], [], [], []
    estimate, information = 0.0, 1e-9
    max_mass = 4 * mass
    held = None

    def predict(m, x, u):
        """The estimator's one-step prediction with payload m, integrated as the plant integrates
        (its substeps, not found again for each candidate model: most of the estimator's time)."""
        return _plant_model(robot, m, com, loaded.substeps).step(x, u)

    for k in range(steps):
        goal = goal_a if k < pick else goal_b
        if model == "told" and k == pick:
            estimate = mass
        if estimate != held:         # a parameter change makes the C update its matrices
            controller.set_params(payload_mass=estimate, payload_com=com, disturbance_observer_gain=observer_gain,
                                  external_torque=controller.parameters()["external_torque"])
            held = estimate
        step = controller.step(x, goal)
        plant = plain if k < pick else loaded
        x_next = plant.step(x, step.u)
        if model == "estimated":
            low, high = max(estimate - FD_STEP_KG, 0.0), estimate + FD_STEP_KG
            phi = (predict(high, x, step.u) - predict(low, x, step.u)) / (high - low)
            residual = x_next - predict(estimate, x, step.u)
            information = FORGETTING * information + float(phi @ phi)
            estimate = float(np.clip(estimate + float(phi @ residual) / information, 0.0, max_mass))
        estimates.append(controller.parameters()["payload_mass"][0])
        goals.append(goal)
        oks.append(step.ok)
        states.append(x_next)
        x = x_next
    states = np.array(states)
    n = robot.n_joints
    if progress:
        progress(f"[payload] {robot.name} {method} {model}: final mass estimate {estimates[-1]:.3f} kg")
    return PayloadRun(method, model, np.arange(steps + 1) * robot.dt, states[:, n:2 * n],
                      np.array(goals), np.array(estimates), pick, np.array(oks),
                      dict(controller.implementation))


def summarize(robot: Robot, run: PayloadRun) -> dict:
    """Tracking before and after the pick-up, and how the estimate settled."""
    mass = payload_settings(robot).mass_kg
    error = np.rad2deg(np.abs(run.q[1:] - run.q_goal))          # after each step's input
    before, after = slice(0, run.pick_step), slice(run.pick_step, None)
    off = np.abs(run.mass_estimate[after] - mass) > SETTLED_FRACTION * mass
    last_off = int(np.flatnonzero(off)[-1]) + 1 if np.any(off) else 0
    settle_s = None if last_off >= off.size else last_off * robot.dt
    final = max_error_over_last(run.t, run.q, run.q_goal[-1])
    return {"method": run.method, "model": run.model, **run.implementation,
            "rms_error_before_deg": float(np.sqrt(np.mean(error[before] ** 2))),
            "rms_error_after_deg": float(np.sqrt(np.mean(error[after] ** 2))),
            "end_error_deg": final, "reached": bool(np.isfinite(final) and final <= REACHED_DEG),
            "stable": bool(np.all(np.isfinite(run.q)) and np.max(error) < 90.0),
            "solver_failures": int(np.count_nonzero(~run.ok)),
            "final_mass_estimate_kg": float(run.mass_estimate[-1]),
            "estimate_settle_s": settle_s}


def run_payload_study(robot: Robot, methods=("ts", "fs", "ct"), progress=None,
                      plant: PlantChoice = PlantChoice(), observer_gain: float = 0.0) -> tuple[dict, dict]:
    """(JSON result, runs by (method, model)) over every method and model."""
    mass, com, a_deg, b_deg, before_s, after_s = astuple(payload_settings(robot))
    runs = {(m, model): run_payload(robot, m, model, progress, plant, observer_gain)
            for m in methods for model in MODELS}
    return ({"robot": robot.name, "joint_names": robot.joint_names, "dt_s": robot.dt, **plant.describe(), "observer_gain": observer_gain,
             "payload_kg": mass,
             "payload_com_m": list(com), "goal_a_offset_deg": a_deg, "goal_b_offset_deg": b_deg,
             "pick_up_s": before_s, "after_s": after_s, "forgetting": FORGETTING,
             "settled_fraction": SETTLED_FRACTION, "reached_deg": REACHED_DEG,
             "reached_window_s": WINDOW_S,
             "runs": [summarize(robot, run) for run in runs.values()]}, runs)


def payload_table(result: dict) -> str:
    lines = ["| method | controller's model | RMS error before (deg) | RMS error after (deg) | "
             "end error (deg) | reached | mass estimate (kg) | estimate within 10 % after (s) |",
             "|---|---|---:|---:|---:|---|---:|---:|"]
    for r in result["runs"]:
        settle = "—" if r["estimate_settle_s"] is None else f"{r['estimate_settle_s']:.2f}"
        lines.append(f"| {METHOD_LABELS[r['method']]} | {r['model']} | {r['rms_error_before_deg']:.2f} | "
                     f"{r['rms_error_after_deg']:.2f} | {r['end_error_deg']:.2f} | "
                     f"{'yes' if r['reached'] else '**no**'} | {r['final_mass_estimate_kg']:.3f} | {settle} |")
    return "\n".join(lines)


def plot_payload(robot: Robot, runs: dict, path) -> None:
    plt = pyplot()
    styles = {"nominal": ":", "told": "-", "estimated": "--"}
    fig, (ax_err, ax_mass) = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True)
    for (method, model), run in runs.items():
        error = np.rad2deg(np.max(np.abs(run.q[1:] - run.q_goal), axis=1))
        ax_err.semilogy(run.t[1:], np.maximum(error, 1e-4), color=METHOD_COLORS[method],
                        ls=styles[model], label=f"{METHOD_LABELS[method]}, {model}")
        if model == "estimated":
            ax_mass.plot(run.t[1:], run.mass_estimate, color=METHOD_COLORS[method],
                         label=METHOD_LABELS[method])
    first = next(iter(runs.values()))
    for ax in (ax_err, ax_mass):
        ax.axvline(first.t[first.pick_step], color="k", lw=0.8)
    ax_mass.axhline(payload_settings(robot).mass_kg, color="k", ls=":", lw=0.8)
    ax_err.set_ylabel("max |q - goal| (deg)")
    ax_mass.set_ylabel("payload estimate (kg)")
    ax_mass.set_xlabel("t (s); pick-up at the vertical line")
    ax_err.legend(fontsize=6, ncol=3)
    ax_mass.legend(fontsize=7)
    ax_err.set_title(f"{robot.name}: payload pick-up")
    save_figure(fig, path)


@click.command("payload")
@click.argument("robot", type=ROBOT)
@methods_option
@json_option("Write each run's tracking errors and mass estimate here.")
@plot_option("PNG: the tracking error of every run and the estimates against time.")
@observer_option
@plant_option
def payload_command(robot, methods, json_file, plot_file, observer_gain, plant):
    """A payload picked up mid-run: each method with the nominal model, told the payload, and
    estimating its mass on line (the paper's future work)."""
    result, runs = run_payload_study(robot, methods, progress=progress, plant=plant, observer_gain=observer_gain)
    click.echo(payload_table(result))
    write_outputs(result, json_file, plot_file,
                  lambda path: plot_payload(robot, runs, path))
