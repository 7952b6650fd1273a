"""`make demo`: the paper's study, written to a results folder as a Markdown report, PNGs and JSON.

Sections: model accuracy (Sec. V, Fig. 3) on the three paper robots, Baxter step tests (Sec. VI,
Table I, Fig. 4), the nonlinear MPC baseline beside them, robustness (Sec. VII, Fig. 5),
Nightcrawler (Sec. VIII-B, Fig. 8), the 7-DoF Baxter (Sec. VIII-A) and its pose-to-pose moves
(Figs. 6-7), the payload pick-up, the compute time and a short tuning study (the paper's claim
that CT is easier to tune; `make tune` runs the full one). Every comparison with the paper in the
report is computed from the
measured data against the paper's published numbers (PAPER_TABLE_I) and statements.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

import numpy as np

from .compiled import default_folder, folder_fits
from .generate_command import generate_robot
from linmpc.codegen.methods import methods_for
from linmpc.codegen.mpc_settings import MpcSettings
from linmpc.codegen.robot import load_robot
from .studies import accuracy, payload, poses
from .studies.metrics import REACHED_DEG, WINDOW_S
from .studies.output import write_json
from .studies.robustness import INERTIA_SCALES, plot_robustness, robustness_table, run_robustness
from .studies.steps import (METRIC_HEADERS, metrics_table, plot_planned_pressures, plot_responses,
                            PAPER_TABLE_I, run_steps, spring_torque, step_tests, steps_result,
                            timing_table, with_input_bounds)
from .studies.style import METHOD_LABELS

ACCURACY_ROBOTS = ("baxter", "baxter7", "nightcrawler")
PAYLOAD_ROBOTS = ("baxter7", "nightcrawler")
# The demo's tuning study: a short budget (`make tune` runs 100 trials), in two local processes,
# that keeps `make demo` within 10 minutes on 2 cores.
TUNE_ROBOTS = ("baxter", "baxter7", "nightcrawler")
TUNE_TRIALS = 6
TUNE_SENSITIVITY_SAMPLES = 2
TUNE_JOBS = 2
METHODS = ("ts", "fs", "ct")
# The nonlinear MPC baseline's run, s: Fig. 4's step settles in under 0.2 s, and each of its
# steps costs about 0.5 s of IPOPT (so 150 steps, not Table I's four tests of 300)
NMPC_DURATION_S = 0.5
# The robots whose generated C library is built up front when it does not fit (timed in the report);
# a controller generates any other folder it needs itself.
GENERATED_ROBOTS = ("baxter", "baxter7", "nightcrawler")


def _mean(values) -> float:
    return float(np.mean(np.asarray(values, dtype=float)))


def _table_i_comparison(result: dict) -> list[str]:
    lines = ["| method | metric | paper (links 1-3) | measured (links 1-3) |", "|---|---|---|---|"]
    for method, paper in PAPER_TABLE_I.items():
        if method not in result["methods"]:
            continue
        ours = result["methods"][method]
        for metric, values in paper.items():
            fmt = "{:.1f}" if metric == "overshoot_pct" else "{:.3f}"
            measured = ", ".join("—" if not np.isfinite(v) else fmt.format(v) for v in ours[metric])
            lines.append(f"| {METHOD_LABELS[method]} | {METRIC_HEADERS[metric]} | {', '.join(f'{v:g}' for v in values)} "
                         f"| {measured} |")
    methods = [m for m in PAPER_TABLE_I if m in result["methods"]]
    ours_os = {m: _mean(result["methods"][m]["overshoot_pct"]) for m in methods}
    paper_os = {m: _mean(PAPER_TABLE_I[m]["overshoot_pct"]) for m in methods}
    ours_rise = {m: _mean(result["methods"][m]["rise_s"]) for m in methods}
    most, paper_most = max(ours_os, key=ours_os.get), max(paper_os, key=paper_os.get)
    fastest = min(ours_rise, key=ours_rise.get)
    paper_rise = ", ".join(f"{METHOD_LABELS[m]} {_mean(PAPER_TABLE_I[m]['rise_s']):.3f} s" for m in methods)
    lines += ["", f"- Largest mean overshoot: {METHOD_LABELS[most]} ({ours_os[most]:.1f} %); in the paper "
              f"{METHOD_LABELS[paper_most]} ({paper_os[paper_most]:.1f} %)"
              + (" — agrees." if most == paper_most else " — **disagrees**."),
              f"- Fastest mean rise: {METHOD_LABELS[fastest]} ({ours_rise[fastest]:.3f} s); the paper's "
              f"means are {paper_rise}."]
    gap = {m: abs(ours_os[m] - paper_os[m]) for m in methods}
    lines.append("- Overshoot, measured vs paper (mean over links): "
                 + "; ".join(f"{METHOD_LABELS[m]} {ours_os[m]:.1f} % vs {paper_os[m]:.1f} %" for m in methods)
                 + f". The largest gap is {METHOD_LABELS[max(gap, key=gap.get)]}'s.")
    ts, fs = result["methods"].get("ts"), result["methods"].get("fs")
    if ts and fs:
        diff = max(float(np.max(np.abs(np.asarray(ts[k]) - np.asarray(fs[k])) / np.maximum(1e-9, np.abs(ts[k]))))
                   for k in ("rise_s", "settle_s"))
        lines.append(f"- TS and FS differ by at most {100 * diff:.0f} % in rise and settling time here; "
                     "the paper's FS overshot far more than its TS (62 % vs 0.6 % on link 1).")
    return lines


def _robustness_findings(result: dict) -> list[str]:
    variants = result["variants"]
    methods = list(next(iter(variants.values()))["methods"])
    lines = []
    inertia = [k for k in variants if k.startswith("inertia_")]
    for m in methods:
        unstable = [variants[k]["label"] for k in inertia if not variants[k]["methods"][m]["stable"]]
        lines.append(f"- {METHOD_LABELS[m]} with the mass/inertia sweep: "
                     + (f"unstable with {', '.join(unstable)}." if unstable else "stable at every scale."))
    ts_unstable = any(not variants[k]["methods"]["ts"]["stable"] for k in inertia) if "ts" in methods else None
    if ts_unstable is not None:
        lines.append("- The paper found TS-MPC unstable under the +-100 % perturbation and FS/CT almost "
                     "unaffected: " + ("agrees for TS." if ts_unstable else "**disagrees** — TS stayed stable here."))
    nominal = variants.get("inertia_x1")
    kd = next((v for k, v in variants.items() if k.startswith("kd_")), None)
    if nominal and kd:
        rows = []
        for m in methods:
            a, b = nominal["methods"][m], kd["methods"][m]
            rows.append(f"{METHOD_LABELS[m]}: rise {_mean(a['rise_s']):.3f} -> {_mean(b['rise_s']):.3f} s, "
                        f"settle {_mean(a['settle_s']):.3f} -> {_mean(b['settle_s']):.3f} s, "
                        f"overshoot {_mean(a['overshoot_pct']):.1f} -> {_mean(b['overshoot_pct']):.1f} %")
        lines.append("- Kd x3 vs nominal (means over links): " + "; ".join(rows) + ". The paper: overshoot "
                     "and settling got worse for every method, rise time barely changed, TS did best.")
    return lines


def _nightcrawler_findings(result: dict) -> list[str]:
    lines = []
    for m, s in result["methods"].items():
        lines.append(f"- {METHOD_LABELS[m]}: reached {sum(s['reached'])}/{len(s['reached'])} goals (within "
                     f"{REACHED_DEG:g} deg over the last {WINDOW_S:g} s), "
                     f"worst final error {max(float(np.max(e)) for e in s['final_error_deg']):.2f} deg, "
                     f"mean overshoot {_mean(s['overshoot_pct']):.1f} %, "
                     f"{s['control_rate_hz']:.0f} Hz sustained (median step {s['step_time_ms']['median']:.2f} ms; "
                     f"the robot runs at {result['control_rate_robot_hz']:.0f} Hz).")
    if "fs" in result["methods"]:
        fs = result["methods"]["fs"]
        sse = max(float(np.max(e)) for e in fs["final_error_deg"])
        lines.append(f"- The paper's FS-MPC kept over 30 deg of steady-state error and ran at most at 20 Hz; "
                     f"here FS ends within {sse:.2f} deg at {fs['control_rate_hz']:.0f} Hz"
                     + (" — **disagrees** (our model is a stand-in for the real robot, "
                        "with no unmodelled nonlinearities)." if sse < 30 else " — agrees."))
    return lines


def _seven_dof_findings(result: dict, three_dof: dict) -> list[str]:
    lines = []
    for m, s in result["methods"].items():
        small = three_dof["methods"].get(m)
        ratio = (f", {s['step_time_ms']['median'] / small['step_time_ms']['median']:.1f}x its 3-DoF step"
                 if small else "")
        lines.append(f"- {METHOD_LABELS[m]}: median step {s['step_time_ms']['median']:.2f} ms{ratio}; "
                     f"reached {sum(s['reached'])}/{len(s['reached'])} goals (within {REACHED_DEG:g} deg "
                     f"over the last {WINDOW_S:g} s); "
                     f"mean rise {_mean(s['rise_s']):.3f} s, mean overshoot {_mean(s['overshoot_pct']):.1f} %.")
    if {"ts", "ct"} <= set(result["methods"]):
        ts, ct = (result["methods"][m]["step_time_ms"]["median"] for m in ("ts", "ct"))
        backends = {result["methods"][m]["backend"] for m in ("ts", "ct")}
        lines.append(f"- CT's step is {ts / ct:.1f}x faster than TS's at 7 DoF ({' and '.join(sorted(backends))} "
                     "backend). The paper ran only CT on the 7-DoF arm because TS and FS did not scale.")
    return lines


def _peak_effort_ratio(robot, runs: dict) -> dict[str, float]:
    """Per method, the largest |Kp (qdes - q)| over its runs, as a multiple of the joint's URDF
    effort limit: how far past the limit an unbounded qdes asks the impedance controller to go."""
    return {m: max(float(np.max(np.abs(spring_torque(robot, r)) / robot.effort_limit))
                   for r in method_runs)
            for m, method_runs in runs.items()}


def step_study(robot, out: Path, name: str, title: str | None = None, progress=None, tests=None,
               duration=None, inputs: bool = False, real_limits: bool = False) -> tuple[dict, dict]:
    """Every method on the robot's step tests (the first ``tests`` of them, all if None):
    ``<name>.json`` and, with a title, ``<name>.png`` (with ``inputs``, the inputs against their
    bounds beside the angles). Returns (JSON result, runs per method)."""
    chosen = step_tests(robot)[:tests]
    runs = run_steps(robot, METHODS, chosen, duration, progress=progress, real_limits=real_limits)
    result = steps_result(robot, runs, chosen)
    result["plant_real_limits"] = real_limits
    write_json(out / f"{name}.json", result)
    if title:
        plot_responses(robot, {m: r[0] for m, r in runs.items()}, out / f"{name}.png", title,
                       inputs=inputs)
    return result, runs


def _table(result: dict, robot) -> str:
    return metrics_table([(METHOD_LABELS[m], s) for m, s in result["methods"].items()], robot.joint_names)


def nmpc_section(robot, out: Path, progress=None, duration: float = NMPC_DURATION_S) -> list[str]:
    """The nonlinear MPC baseline beside the linearized MPCs on the robot's first step test,
    ``duration`` s (the baseline's solves take most of the demo's time otherwise):
    ``steps_<robot>_nmpc.{json,png}`` and the report's lines."""
    test = step_tests(robot)[0]
    runs = run_steps(robot, [*METHODS, "nmpc"], [test], duration, progress=progress)
    result = steps_result(robot, runs, [test])
    name = f"steps_{robot.name}_nmpc"
    write_json(out / f"{name}.json", result)
    plot_responses(robot, {m: r[0] for m, r in runs.items()}, out / f"{name}.png",
                   f"{robot.name}: the linearized MPCs and the nonlinear MPC ({test.note})")
    s = result["methods"]["nmpc"]
    gaps = []
    for m in METHODS:
        other = result["methods"][m]
        gaps.append(f"{METHOD_LABELS[m]} {_mean(other['rise_s']) - _mean(s['rise_s']):+.3f} s rise, "
                    f"{_mean(other['overshoot_pct']) - _mean(s['overshoot_pct']):+.1f} % overshoot, "
                    f"{float(np.sum(other['work_j']) - np.sum(s['work_j'])):+.2f} J")
    return [f"## Nonlinear MPC baseline ({robot.name})", "",
            f"TS's problem (cost, horizon of {MpcSettings.from_robot(robot, 'ts').horizon} steps, hold, "
            "input bounds) on the nonlinear model itself: multiple shooting with the plant's "
            "zero-order-hold RK4, solved by IPOPT through CasADi's nlpsol in Python (backend "
            f"`{s['backend']}`), warm-started from the shifted last solution; beside it the "
            f"linearized MPCs on the same test ({test.note}, {duration:g} s). The baseline is the "
            "upper bound on control quality, not a real-time controller: its median step took "
            f"{s['step_time_ms']['median']:.0f} ms against the robot's {1e3 * robot.dt:.2f} ms period.", "",
            _table(result, robot), "",
            "Each linearization against the baseline (mean over links of rise and overshoot, "
            "summed actuator work): " + "; ".join(gaps) + ".", "",
            timing_table([(robot.name, result)]), "",
            f"![{robot.name} nonlinear MPC]({name}.png)", ""]


def run_demo(out: Path, progress: Callable[[str], None] = lambda line: None,
             accuracy_robots=ACCURACY_ROBOTS, generated_robots=GENERATED_ROBOTS, tests=None,
             duration=None, inertia_scales=INERTIA_SCALES, payload_robots=PAYLOAD_ROBOTS,
             tune_robots=TUNE_ROBOTS, tune_trials=TUNE_TRIALS,
             tune_sensitivity_samples=TUNE_SENSITIVITY_SAMPLES, tune_jobs=TUNE_JOBS,
             nmpc_duration: float | None = NMPC_DURATION_S,
             poses_duration: float | None = poses.DURATION_S) -> Path:
    """Every study into ``out``; returns the report's path. The defaults are `make demo`'s; the
    others make a smaller demo: ``accuracy_robots``, ``generated_robots`` (generated and compiled
    up front if their folder does not fit; any other controller generates its own on first use), the first ``tests`` step tests per
    robot, ``duration`` s per test (None: the robot's own), the robustness sweep's scales, the
    tuning study's robots, trials per method (also baxter's Table I fit), sensitivity samples and
    processes (its step tests are always the robots' own four), the nonlinear MPC baseline's run
    beside baxter's first step test (``nmpc_duration`` s; None: none) and the pose-to-pose moves
    (``poses_duration`` s each; None: none)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()

    def stamp(message):
        progress(f"[demo {time.perf_counter() - started:5.0f} s] {message}")

    generation = []
    for name in generated_robots:
        robot = load_robot(name)
        if folder_fits(robot):
            stamp(f"{name}: the C controllers in {default_folder(robot)} fit, not rebuilt")
        else:
            stamp(f"generating and compiling the C controllers of {name}")
            start = time.perf_counter()
            generate_robot(robot, reuse=True)
            generation.append(f"{name} {time.perf_counter() - start:.0f} s")
    report = ["# linmpc: reproduction of Terry, Rupert, Killpack 2017", "",
              "Generated by `make demo` (`linmpc demo --out results`). Every closed loop runs the "
              "generated C controllers of `generated/<robot>/`"
              + (f" (generated and compiled this run: {', '.join(generation)})" if generation else "")
              + "; the robustness sweep's perturbed models run the same library with their masses, "
              "inertias and Kd as run-time parameters, the effort-bounded Baxter a library of its "
              "own (its bounds shape the code). The compute-time table names the backend and "
              "solver that ran each. All times are wall-clock on the machine that ran this.", ""]

    report += ["## Model accuracy (Sec. V, Fig. 3)", ""]
    for name in accuracy_robots:
        stamp(f"accuracy: {name}")
        robot = load_robot(name)
        study = accuracy.run_accuracy_study(robot, progress=progress)
        result = study.to_json()
        write_json(out / f"accuracy_{name}.json", result)
        accuracy.plot_predictions(study, out / f"accuracy_{name}.png")
        sweep = accuracy.horizon_plot_path(out / f"accuracy_{name}.png")
        accuracy.plot_horizon_sweep(result, sweep)
        report += [f"### {name}", "", accuracy.format_table(result), "",
                   f"![{name} accuracy](accuracy_{name}.png)", "",
                   f"![{name} error against horizon length]({sweep.name})", ""]

    stamp("step tests: baxter (Table I, Fig. 4)")
    baxter = load_robot("baxter")      # unbounded qdes, as in the paper (its robot file says why)
    tests_run = step_tests(baxter)[:tests]
    baxter_result, baxter_runs = step_study(baxter, out, "steps_baxter",
                                            "baxter: MPC on three links (Fig. 4 step)", progress,
                                            tests, duration)
    peak = _peak_effort_ratio(baxter, baxter_runs)
    stamp("step tests: baxter with the URDF effort limit")
    bounded = with_input_bounds(baxter, "effort")
    bounded_result, _ = step_study(bounded, out, "steps_baxter_effort_bounded",
                                   "baxter, |Kp (qdes - q)| within the URDF effort limit",
                                   progress, tests, duration, inputs=True)
    stamp("step tests: baxter against a plant with the arm's real limits")
    limited_result, _ = step_study(baxter, out, "steps_baxter_real_limits", None, progress, tests,
                                   duration, real_limits=True)
    torque_bounded = with_input_bounds(baxter, "torque")
    limited_bounded_result, _ = step_study(torque_bounded, out, "steps_baxter_real_limits_torque_bounded",
                                           None, progress, tests, duration, real_limits=True)

    def reached(result):
        return ", ".join(f"{METHOD_LABELS[m]} {sum(s['reached'])}/{len(s['reached'])}"
                         for m, s in result["methods"].items())

    report += ["## Baxter step tests (Sec. VI, Table I, Fig. 4)", "",
               f"Mean over {len(tests_run)} step tests: "
               + "; ".join(f"{t.start_deg} -> {t.goal_deg} deg ({t.note})" for t in tests_run) + ".",
               "No torque limit on qdes, as in the paper's simulation (the robot file's default). "
               "Actuator work (the paper's future work, energy): the integral over a test of the sum "
               "over joints of |tau qd|, tau the actuation model's joint torque, Kp (qdes - q) - Kd qd "
               "for the impedance arms; for Nightcrawler the chambers' torque less the joint's "
               "stiffness and damping (the paper gives no chamber volume model, so this is the "
               "mechanical work at the joint, not the pneumatic energy):", "",
               _table(baxter_result, baxter), "",
               "Against the paper's Table I:", "", *_table_i_comparison(baxter_result), "",
               "![baxter steps](steps_baxter.png)", "",
               "Unbounded, the largest spring torque |Kp (qdes - q)| the MPC asks for is "
               + ", ".join(f"{METHOD_LABELS[m]} {r:.0f}x" for m, r in peak.items())
               + " the URDF's effort limit (50 N*m). With qdes bounded so Kp (qdes - q) stays within "
               "it (`--input-bounds effort`):", "",
               _table(bounded_result, baxter), "",
               "![baxter effort-bounded](steps_baxter_effort_bounded.png)", "",
               "### Against a plant with the arm's real limits", "",
               "The plant clamps the actuator torque at the URDF effort limits (50 N*m) and adds "
               "the URDF's joint damping (0.7 N*m*s/rad), which the model has neither of. The "
               f"unbounded MPC of Table I (goals reached: {reached(limited_result)}):", "",
               _table(limited_result, baxter), "",
               "The MPC with the stage-wise torque bound |Kp (qdes_k - q_k) - Kd qd_k| <= the effort "
               f"limit (`input_bounds = \"torque\"`; goals reached: {reached(limited_bounded_result)}):", "",
               _table(limited_bounded_result, baxter), ""]

    if nmpc_duration:
        stamp("nonlinear MPC baseline: baxter, first step test")
        report += nmpc_section(baxter, out, progress, nmpc_duration)

    stamp("robustness: baxter (Sec. VII, Fig. 5)")
    robust, robust_runs = run_robustness(baxter, METHODS, progress=progress, scales=inertia_scales,
                                         tests=tests_run, duration=duration)
    write_json(out / "robustness_baxter.json", robust)
    metrics_figure = plot_robustness(baxter, robust, robust_runs, out / "robustness_baxter.png")
    report += ["## Robustness (Sec. VII, Fig. 5)", "",
               "Unbounded qdes as in Table I. Controller model's masses and inertias scaled (the "
               "paper's +-100 % read as x0.25 .. x2: -100 % would be massless) and, separately, "
               "its Kd tripled; the plant stays nominal.", "",
               robustness_table(robust), "", *_robustness_findings(robust), "",
               f"![metrics against the perturbation]({metrics_figure.name})", "",
               "![Kd x3](robustness_baxter.png)", ""]

    stamp("Nightcrawler (Sec. VIII-B, Fig. 8)")
    nc = load_robot("nightcrawler")
    nc_result, nc_runs = step_study(nc, out, "nightcrawler",
                                    "nightcrawler: steps of 30, 20, 30 deg (Fig. 8)", progress,
                                    tests, duration, inputs=True)
    plot_planned_pressures(nc, {m: r[0] for m, r in nc_runs.items()}, out / "nightcrawler_plan.png")
    report += ["## Nightcrawler (Sec. VIII-B, Fig. 8)", "",
               f"Stand-in parameters (robots/nightcrawler/robot.toml); mean over {len(nc_result['tests'])} "
               "step tests, the first Fig. 8's 30/20/30 deg.", "", _table(nc_result, nc),
               "", *_nightcrawler_findings(nc_result), "", "![nightcrawler](nightcrawler.png)", "",
               "Each method's plan where an applied pressure is at its bound: the pressures stay "
               "within p_min and p_max over the whole horizon and the last 5 inputs repeat the one "
               "before (Eq. 40):", "", "![nightcrawler plan](nightcrawler_plan.png)", ""]

    stamp("7 DoF: baxter7 (Sec. VIII-A)")
    b7 = load_robot("baxter7")
    b7_result, _ = step_study(b7, out, "steps_baxter7", "baxter7: all seven joints stepping 20 deg",
                              progress, tests, duration)
    report += ["## 7-DoF Baxter (Sec. VIII-A)", "", _table(b7_result, b7),
               "", *_seven_dof_findings(b7_result, baxter_result), "", "![baxter7](steps_baxter7.png)", ""]

    if poses_duration:
        stamp("pose to pose: baxter7 (Sec. VIII-A, Figs. 6-7)")
        result, series = poses.run_poses(b7, methods_for(b7), poses_duration, progress)
        write_json(out / "poses_baxter7.json", result)
        poses.plot_poses(result, series, out / "poses_baxter7.png")
        report += ["## Pose to pose (Sec. VIII-A, Figs. 6-7)", "",
                   "Baxter's right gripper from rest at pose 1 to pose 2 and back, joint goals by "
                   "inverse kinematics of the poses (position and orientation; damped least squares "
                   "from the start pose), against the nonlinear plant, "
                   f"{poses_duration:g} s a move. The paper's Fig. 6 shows its poses only as photographs; "
                   "these are the gripper's poses at two configurations around the start pose, "
                   "rounded (runtime/studies/poses.py says why). "
                   + poses.poses_description(result), "",
                   poses.poses_table(result), "",
                   "Cartesian-MPC is the Cartesian-position MPC of the paper's reference [2], "
                   "which its Fig. 7 compares with CT-MPC: FS's model, its cost on the gripper's "
                   "position only (linearized by the position Jacobian at the measured state), the "
                   "arm's other freedoms left to the velocity and input-rate weights. It brings the "
                   "position to the goal and leaves the orientation where the move takes it; the "
                   "joint-space MPCs (TS, FS, CT) drive both to zero, since the joint goal fixes "
                   "the whole pose, which is the paper's point that CT \"has the potential\" to "
                   "control orientation.", "",
                   "![baxter7 pose to pose](poses_baxter7.png)", ""]

    if payload_robots:
        report += ["## Payload pick-up (future work)", "",
                   "The arm steps to a goal, picks up a payload there and steps on; the controller's "
                   "model ignores the payload (nominal), is told it at the pick-up (told), or "
                   "estimates its mass from the one-step prediction error by recursive least squares "
                   f"(estimated; forgetting factor {payload.FORGETTING}). All through the compiled C, "
                   "the payload a run-time parameter. Reached: within "
                   f"{REACHED_DEG:g} deg over the last {WINDOW_S:g} s.", ""]
        for name in payload_robots:
            rob = load_robot(name)
            result, runs = payload.run_payload_study(rob, progress=progress)
            write_json(out / f"payload_{name}.json", result)
            payload.plot_payload(rob, runs, out / f"payload_{name}.png")
            report += [f"### {name}: {result['payload_kg']:g} kg at {result['payload_com_m']} m in the "
                       "last joint's frame", "", payload.payload_table(result), "",
                       f"![payload {name}](payload_{name}.png)", ""]
    if tune_robots:
        stamp("tuning study")
        from .parallel import Executor
        from .studies.tune import plot_tuning_study, run_tuning_study, tuning_study_report
        with Executor(tune_jobs) as executor:
            study = run_tuning_study(executor, tune_trials, tune_sensitivity_samples, tune_trials,
                                     robots=tune_robots, progress=progress)
        write_json(out / "tune_study.json", study)
        plot_tuning_study(study, out / "tune_study.png")
        report += ["## Tuning study (is CT easier to tune?)", "",
                   "The paper's claim that CT is easier to tune than TS and FS, measured on a short "
                   "budget (`make tune` runs 100 trials per method; `linmpc tune ROBOT --method ct` "
                   "tunes one method and writes its weights into the robot file).", "",
                   *tuning_study_report(study, "tune_study.png"), ""]
    report += ["## Compute time per control step", "",
               "The generated C step's own time (the library's CLOCK_MONOTONIC, `info.step_s`: QP "
               "data, solver update and solve, checks and copies; calling it from Python adds "
               "about 2 us), over every step of the closed loops above.", "",
               timing_table([("baxter", baxter_result), ("baxter, effort-bounded", bounded_result),
                             ("nightcrawler", nc_result), ("baxter7", b7_result)]),
               "", f"The whole demo took {time.perf_counter() - started:.0f} s.", ""]
    path = out / "report.md"
    path.write_text("\n".join(report))
    return path
