"""Model accuracy of the linearizations against the nonlinear plant (paper Sec. V, Fig. 3).

From rest at the robot's start pose a step input is applied and held (impedance: qdes = q_start
+ 20 deg on every joint; pneumatic: the desired pressures that would hold q_start + 20 deg at
rest). The plant (RK4 of the nonlinear model) gives the truth. Every ``horizon`` steps each
method's linear model is rebuilt at the true state, with the applied input as its linearization
input u0, and rolled forward with that input held; the error in q of those open-loop predictions
is what an MPC would plan with.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from linmpc.codegen.linearization import Linearization, make_linearization
from linmpc.codegen.methods import method_class, methods_for

from ..plant import Plant
from linmpc.codegen.robot import Robot
from .output import input_key
from .style import METHOD_COLORS, METHOD_NAMES, pyplot, save_figure

PAPER_DT = 0.005          # s per prediction step (Fig. 3)
PAPER_HORIZON = 30        # steps per prediction horizon (Fig. 3)
STEP_DEG = 20.0
DEFAULT_DURATION = 0.6    # s: four paper horizons
SWEEP_HORIZONS = (5, 10, 15, 20, 30, 40, 50, 60)


def step_input(robot: Robot, step_deg: float = STEP_DEG):
    """(x0 at rest at the start pose, the stepped input, the pose that input holds at rest)."""
    x0, _ = robot.equilibrium()
    q_target = np.clip(robot.q_start + np.deg2rad(step_deg), robot.q_lower, robot.q_upper)
    _, u = robot.equilibrium(q_target)
    return x0, u, q_target


def whole_state_model(linearization: Linearization, x0, u) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Ad, Bd, c) on the whole state of the linear model built at (x0, u): the method's blocks
    (one per joint for CT) placed in their rows and columns."""
    robot = linearization.robot
    ad = np.zeros((robot.n_states, robot.n_states))
    bd = np.zeros((robot.n_states, robot.n_inputs))
    c = np.zeros(robot.n_states)
    for (a, b, offset), block in zip(linearization.evaluate(x0, u), linearization.blocks):
        s = block.states
        ad[np.ix_(s, s)], bd[np.ix_(s, block.inputs)], c[s] = a, b, offset
    return ad, bd, c


def predict(linearization: Linearization, x0, u, steps: int) -> np.ndarray:
    """States x_0 .. x_steps of the linear model built at (x0, u), with u held."""
    ad, bd, c = whole_state_model(linearization, x0, u)
    held = bd @ np.asarray(u, float) + c
    trajectory = np.empty((steps + 1, linearization.robot.n_states))
    trajectory[0] = x0
    for k in range(steps):
        trajectory[k + 1] = ad @ trajectory[k] + held
    return trajectory


def restarted_predictions(linearization: Linearization, x_true: np.ndarray, u, horizon: int,
                          count: int) -> np.ndarray:
    """(count, horizon + 1, n_states): predictions restarted from the truth every ``horizon`` steps."""
    return np.stack([predict(linearization, x_true[j * horizon], u, horizon) for j in range(count)])


def q_errors_deg(robot: Robot, predictions: np.ndarray, x_true: np.ndarray) -> np.ndarray:
    """|q predicted - q true| in degrees, shaped like the predictions (horizon, step, joint)."""
    count, length = predictions.shape[:2]
    horizon = length - 1
    q = slice(robot.n_joints, 2 * robot.n_joints)
    truth = np.stack([x_true[j * horizon: j * horizon + length] for j in range(count)])
    return np.rad2deg(np.abs(predictions[..., q] - truth[..., q]))


def summarize(errors: np.ndarray) -> dict:
    """RMS and max per joint over all horizons and per horizon.

    Step 0 of a horizon is the restart from the true state (error 0 by construction), so the
    statistics cover the predicted steps 1 .. horizon.
    """
    predicted = errors[:, 1:]
    return {
        "rms_deg": np.sqrt(np.mean(predicted ** 2, axis=(0, 1))).tolist(),
        "max_deg": np.max(predicted, axis=(0, 1)).tolist(),
        "per_horizon": {
            "rms_deg": np.sqrt(np.mean(predicted ** 2, axis=1)).tolist(),
            "max_deg": np.max(predicted, axis=1).tolist(),
        },
    }


@dataclass
class AccuracyStudy:
    """The truth, every method's restarted predictions and their errors."""

    robot: Robot              # with the study's dt
    horizon: int
    step_deg: float
    u: np.ndarray             # the held step input
    q_target: np.ndarray      # the pose u holds at rest (qdes for impedance robots)
    t: np.ndarray             # times of the main study's steps, s
    x_sweep: np.ndarray       # plant states over the horizon sweep's steps
    predictions: dict         # method -> (horizons, horizon + 1, n_states)
    errors: dict              # method -> (horizons, horizon + 1, n_joints), deg
    sweep: dict               # horizon length -> method -> errors as above

    @property
    def horizon_count(self) -> int:
        return (len(self.t) - 1) // self.horizon

    @property
    def x_true(self) -> np.ndarray:
        """The plant states at t: the start of the sweep's."""
        return self.x_sweep[:len(self.t)]

    def to_json(self) -> dict:
        robot = self.robot
        sweep_lengths = sorted(self.sweep)
        return {
            "robot": robot.name,
            "dt_s": robot.dt,
            "horizon_steps": self.horizon,
            "horizon_count": self.horizon_count,
            "duration_s": float(self.t[-1]),
            "step_deg": self.step_deg,
            "joint_names": robot.joint_names,
            input_key(robot): self.u.tolist(),
            "horizon_start_s": [float(self.t[j * self.horizon]) for j in range(self.horizon_count)],
            "methods": {m: summarize(e) for m, e in self.errors.items()},
            "horizon_sweep": {
                "horizon_steps": sweep_lengths,
                "methods": {m: {key: [summarize(self.sweep[h][m])[key] for h in sweep_lengths]
                                for key in ("rms_deg", "max_deg")}
                            for m in self.errors},
            },
        }


def run_accuracy_study(robot: Robot, horizon: int = PAPER_HORIZON, dt: float | None = PAPER_DT,
                       duration: float = DEFAULT_DURATION, step_deg: float = STEP_DEG,
                       sweep_horizons=SWEEP_HORIZONS,
                       progress: Callable[[str], None] = lambda line: None) -> AccuracyStudy:
    """The study over the whole horizons that fit in ``duration`` (dt None: the robot's own).

    The horizon sweep restarts every h steps over max(duration, longest h), so every length in
    it gets at least one whole horizon.
    """
    if horizon < 1:
        raise ValueError(f"horizon must be at least 1 step, got {horizon}")
    if any(h < 1 for h in sweep_horizons):
        raise ValueError(f"sweep horizons must be at least 1 step, got {list(sweep_horizons)}")
    robot = robot if dt is None else robot.with_changes(dt=dt)
    steps = int(round(duration / robot.dt))
    count = steps // horizon
    if count < 1:
        raise ValueError(f"duration {duration} s is shorter than one horizon "
                         f"({horizon} steps of {robot.dt:g} s = {horizon * robot.dt:g} s)")
    sweep_steps = max([steps, *sweep_horizons])
    x0, u, q_target = step_input(robot, step_deg)

    plant = Plant(robot)
    progress(f"{robot.name}: simulating the plant for {sweep_steps} steps of {robot.dt:g} s "
             f"({plant.substeps} RK4 substeps each)")
    x_true = plant.simulate(x0, np.tile(u, (sweep_steps, 1)))

    predictions, errors, sweep = {}, {}, {h: {} for h in sweep_horizons}
    # a method that predicts with another's model (the Cartesian MPC: FS's) adds no row of its own
    for method in [m for m in methods_for(robot) if method_class(m).prediction_model_of is None]:
        progress(f"{robot.name}: {METHOD_NAMES[method]} predictions, {count} horizons of {horizon} steps "
                 f"and the sweep over {', '.join(map(str, sweep_horizons))} steps")
        linearization = make_linearization(robot, method)
        predictions[method] = restarted_predictions(linearization, x_true, u, horizon, count)
        errors[method] = q_errors_deg(robot, predictions[method], x_true)
        for h in sweep_horizons:
            swept = restarted_predictions(linearization, x_true, u, h, sweep_steps // h)
            sweep[h][method] = q_errors_deg(robot, swept, x_true)
    main_steps = count * horizon
    t = np.arange(main_steps + 1) * robot.dt
    return AccuracyStudy(robot, horizon, step_deg, u, q_target, t, x_true, predictions, errors, sweep)


def format_table(result: dict) -> str:
    """Markdown: per method and joint, RMS / max error of each horizon and overall, like the
    paper's tables; then the RMS error over all joints against horizon length."""
    starts = result["horizon_start_s"]
    dt, horizon = result["dt_s"], result["horizon_steps"]
    names = result["joint_names"]
    cells = [f"{s:.3f}-{s + horizon * dt:.3f} s" for s in starts] + ["overall"]
    lines = [f"{result['robot']}: prediction error in q (deg) after a {result['step_deg']:g} deg step, "
             f"{len(starts)} horizons of {horizon} steps x {dt:g} s, RMS / max", "",
             "| method | joint | " + " | ".join(cells) + " |", "|---|---|" + "---:|" * len(cells)]
    for method, stats in result["methods"].items():
        for i, name in enumerate(names):
            row = [f"{r[i]:.3f} / {m[i]:.3f}" for r, m in
                   zip(stats["per_horizon"]["rms_deg"], stats["per_horizon"]["max_deg"])]
            row.append(f"{stats['rms_deg'][i]:.3f} / {stats['max_deg'][i]:.3f}")
            label = METHOD_NAMES.get(method, method) if i == 0 else ""
            lines.append(f"| {label} | {name} | " + " | ".join(row) + " |")
    sweep = result["horizon_sweep"]
    lines += ["", "RMS error over all joints (deg) against horizon length (steps):", "",
              "| method | " + " | ".join(str(h) for h in sweep["horizon_steps"]) + " |",
              "|---|" + "---:|" * len(sweep["horizon_steps"])]
    for method, stats in sweep["methods"].items():
        overall = [np.sqrt(np.mean(np.square(r))) for r in stats["rms_deg"]]
        lines.append(f"| {METHOD_NAMES.get(method, method)} | " + " | ".join(f"{v:.3f}" for v in overall) + " |")
    return "\n".join(lines)


def plot_predictions(study: AccuracyStudy, path: Path) -> None:
    """Fig. 3 for every joint: truth, each method's restarted predictions and qdes (left), and
    the prediction errors on their own log scale (right: 0.001-1 deg errors vanish on the
    angles' 20-70 deg axes)."""
    plt = pyplot()
    robot, horizon = study.robot, study.horizon
    n = robot.n_joints
    fig, axes = plt.subplots(n, 2, figsize=(12, 2.0 * n + 0.4), sharex=True, squeeze=False)
    for i in range(n):
        ax, err_ax = axes[i]
        ax.plot(study.t, np.rad2deg(study.x_true[:, n + i]), "k", lw=1.5, label="q (nonlinear plant)")
        for method, predictions in study.predictions.items():
            color, name = METHOD_COLORS.get(method), METHOD_NAMES.get(method, method)
            for j, trajectory in enumerate(predictions):
                t = study.t[j * horizon: (j + 1) * horizon + 1]
                ax.plot(t, np.rad2deg(trajectory[:, n + i]), ":", color=color, lw=1.8,
                        label=f"q {name}" if j == 0 else None)
                # step 0 of each horizon is the restart (error 0, off a log scale)
                err_ax.plot(t[1:], study.errors[method][j, 1:, i], color=color, lw=1.2,
                            label=name if j == 0 else None)
        ax.axhline(np.rad2deg(study.q_target[i]), color="0.4", ls="--", lw=1,
                   label="q_des (pose the step input holds)")
        for j in range(1, study.horizon_count):
            for a in (ax, err_ax):
                a.axvline(study.t[j * horizon], color="0.85", lw=0.8, zorder=0)
        ax.set_ylabel(f"{robot.joint_names[i]}\n(deg)")
        err_ax.set_yscale("log")
        err_ax.set_ylabel("|q pred - q| (deg)", fontsize=8)
        err_ax.grid(True, which="both", alpha=0.3)
    axes[0, 0].legend(loc="best", fontsize=7)
    axes[0, 1].legend(loc="best", fontsize=7)
    axes[0, 0].set_title(f"{robot.name}: linear predictions restarted every {horizon} steps "
                         f"of {robot.dt:g} s after a {study.step_deg:g} deg step", fontsize=9)
    axes[0, 1].set_title("prediction error in q", fontsize=9)
    for a in axes[-1]:
        a.set_xlabel("time (s)")
    save_figure(fig, path)


def plot_horizon_sweep(result: dict, path: Path) -> None:
    """RMS (solid) and max (dashed) error over all joints against horizon length, per method."""
    plt = pyplot()
    sweep = result["horizon_sweep"]
    steps = np.array(sweep["horizon_steps"])
    fig, ax = plt.subplots(figsize=(6, 4))
    for method, stats in sweep["methods"].items():
        color, label = METHOD_COLORS.get(method), METHOD_NAMES.get(method, method)
        rms = [np.sqrt(np.mean(np.square(r))) for r in stats["rms_deg"]]
        worst = [max(m) for m in stats["max_deg"]]
        ax.plot(steps, rms, "o-", color=color, label=f"{label} RMS")
        ax.plot(steps, worst, "s--", color=color, label=f"{label} max", alpha=0.7)
    ax.axvline(result["horizon_steps"], color="0.7", lw=0.8)
    ax.set_yscale("log")
    ax.set_xlabel(f"horizon length (steps of {result['dt_s']:g} s)")
    ax.set_ylabel("prediction error in q (deg)")
    ax.set_title(f"{result['robot']}: error growth with horizon length")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=3)
    save_figure(fig, path)


def horizon_plot_path(plot_path: Path) -> Path:
    """Where the horizon-growth figure goes: beside the Fig. 3 plot, with a suffix."""
    return plot_path.with_name(f"{plot_path.stem}_horizons{plot_path.suffix or '.png'}")

