"""`make demo`: the paper's study, written to a results folder as a Markdown report, PNGs and JSON.

One function per section of the report, in SECTIONS' order: model accuracy (Sec. V, Fig. 3) and
its error bounds, the step tests of each robot (Table I, Fig. 4 and its effort-bounded and
real-limits variants; Nightcrawler's Fig. 8; the 7-DoF arm), the nonlinear MPC baseline,
robustness (Sec. VII, Fig. 5), what the model leaves out (the paper's hardware results), pose to
pose (Figs. 6-7), the payload pick-up, a short tuning study (the paper's claim that CT is easier
to tune; `make tune` runs the full one) and the compute time. Which robots a section takes is
their robot files' word ([studies] default); what the paper published that a section compares
with (Table I, its statements) is in the files too ([studies.steps]). Every number in the
report's prose is read from the robot or the run. The sections between the first (the libraries)
and the last (the compute time) run in parallel processes, one per core.
"""
from __future__ import annotations

import multiprocessing
import os
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np

from .compiled import default_folder, folder_fits
from .generate_command import generate_robot
from linmpc.codegen.methods import methods_for
from linmpc.codegen.mpc_settings import MpcSettings
from linmpc.codegen.robot import load_robot
from .studies import accuracy, error_bounds, mismatch, payload, poses
from .studies.metrics import REACHED_DEG, WINDOW_S
from .studies.output import write_json
from .studies.robustness import INERTIA_SCALES, plot_robustness, robustness_table, run_robustness
from .studies.steps import (METRIC_HEADERS, format_metric, metrics_table, plot_planned_pressures,
                            plot_responses, run_steps, spring_torque, step_tests, steps_result,
                            timing_table, with_input_bounds)
from .studies.study_settings import STUDIES, robots_for, step_settings
from .studies.style import METHOD_LABELS
from .mujoco_plant import MujocoPlant
from .parallel import Executor
from .plants import PlantChoice
from .video import frames, write_gif

# The demo's tuning study: a short budget (`make tune` runs 100 trials), in two local processes,
# that keeps `make demo` within 10 minutes on 2 cores.
TUNE_TRIALS = 6
TUNE_SENSITIVITY_SAMPLES = 2
TUNE_JOBS = 2
METHODS = ("ts", "fs", "ct")
VIDEO_METHOD = "ct"       # the step tests and the first move between poses as videos of the paper's method
# The studies of the robot files' [studies] default lists that the demo runs (the benchmark's
# are `make bench`'s).
DEMO_STUDIES = tuple(study for study in STUDIES if study not in ("bench", "bench-horizons"))
# The nonlinear MPC baseline's run, s: Fig. 4's step settles in under 0.2 s, and each of its
# steps costs hundreds of IPOPT's milliseconds (the report gives its median), so 150 steps, not
# Table I's four tests of 300
NMPC_DURATION_S = 0.5
# The mismatch sweep's step tests: the first (the paper's figure's step); its cases (138 of each
# test on baxter, 174 on nightcrawler) are most of a robot's section
MISMATCH_TESTS = 1
SEE_MISMATCH = " (what of the real robot's could explain it: *What the model leaves out*)"


@dataclass
class DemoRun:
    """One demo's settings and what its sections share: the step results (the compute-time
    table and the robots compared with each other read them)."""
    out: Path
    progress: Callable[[str], None]
    robots: dict[str, tuple[str, ...]]      # study -> the robots it runs on
    tests: int | None                       # the first `tests` step tests per robot (None: all)
    duration: float | None                  # s per step test (None: the robot file's)
    inertia_scales: tuple
    tune_trials: int
    tune_sensitivity_samples: int
    tune_jobs: int
    nmpc_duration: float | None
    poses_duration: float | None
    started: float = field(default_factory=time.perf_counter)
    step_results: dict[str, dict] = field(default_factory=dict)     # label -> steps_result

    def stamp(self, message: str) -> None:
        self.progress(f"[demo {time.perf_counter() - self.started:5.0f} s] {message}")


def _mean(values) -> float:
    return float(np.mean(np.asarray(values, dtype=float)))


def _values(array, unit: str) -> str:
    """A per-joint quantity in prose: one value if every joint has it, else the list."""
    distinct = np.unique(np.asarray(array, dtype=float))
    return (f"{distinct[0]:g} {unit}" if distinct.size == 1
            else ", ".join(f"{v:g}" for v in np.asarray(array, dtype=float)) + f" {unit}")


def _degrees(angles) -> str:
    return "(" + ", ".join(f"{a:.1f}" for a in angles) + ")"


def _links(robot) -> str:
    return f"links 1-{robot.n_joints}"


def _table(result: dict, robot) -> str:
    return metrics_table([(METHOD_LABELS[m], s) for m, s in result["methods"].items()], robot.joint_names)


def _reached(result: dict) -> str:
    return ", ".join(f"{METHOD_LABELS[m]} {sum(s['reached'])}/{len(s['reached'])}"
                     for m, s in result["methods"].items())


def _table_i_comparison(result: dict, paper: dict, robot) -> list[str]:
    """The measured step metrics against the paper's Table I (the robot file's) and its verdicts."""
    links = _links(robot)
    lines = [f"| method | metric | paper ({links}) | measured ({links}) |", "|---|---|---|---|"]
    methods = [m for m in paper if m in result["methods"]]
    for method in methods:
        ours = result["methods"][method]
        for metric, values in paper[method].items():
            measured = format_metric(metric, ours[metric])
            lines.append(f"| {METHOD_LABELS[method]} | {METRIC_HEADERS[metric]} | {', '.join(f'{v:g}' for v in values)} "
                         f"| {measured} |")
    ours_os = {m: _mean(result["methods"][m]["overshoot_pct"]) for m in methods}
    paper_os = {m: _mean(paper[m]["overshoot_pct"]) for m in methods}
    ours_rise = {m: _mean(result["methods"][m]["rise_s"]) for m in methods}
    most, paper_most = max(ours_os, key=ours_os.get), max(paper_os, key=paper_os.get)
    fastest = min(ours_rise, key=ours_rise.get)
    paper_rise = ", ".join(f"{METHOD_LABELS[m]} {_mean(paper[m]['rise_s']):.3f} s" for m in methods)
    lines += ["", f"- Largest mean overshoot: {METHOD_LABELS[most]} ({ours_os[most]:.1f} %); in the paper "
              f"{METHOD_LABELS[paper_most]} ({paper_os[paper_most]:.1f} %)"
              + (" — agrees." if most == paper_most else f" — **disagrees**{SEE_MISMATCH}."),
              f"- Fastest mean rise: {METHOD_LABELS[fastest]} ({ours_rise[fastest]:.3f} s); the paper's "
              f"means are {paper_rise}."]
    gap = {m: abs(ours_os[m] - paper_os[m]) for m in methods}
    lines.append("- Overshoot, measured vs paper (mean over links): "
                 + "; ".join(f"{METHOD_LABELS[m]} {ours_os[m]:.1f} % vs {paper_os[m]:.1f} %" for m in methods)
                 + f". The largest gap is {METHOD_LABELS[max(gap, key=gap.get)]}'s.")
    if {"ts", "fs"} <= set(methods):
        ts, fs = result["methods"]["ts"], result["methods"]["fs"]
        diff = max(float(np.max(np.abs(np.asarray(ts[k]) - np.asarray(fs[k])) / np.maximum(1e-9, np.abs(ts[k]))))
                   for k in ("rise_s", "settle_s"))
        lines.append(f"- TS and FS differ by at most {100 * diff:.0f} % in rise and settling time here; "
                     f"the paper's FS overshot far more than its TS ({paper['fs']['overshoot_pct'][0]:g} % "
                     f"vs {paper['ts']['overshoot_pct'][0]:g} % on link 1).")
    return lines


def _claim_findings(result: dict, claims: dict) -> list[str]:
    """The paper's statements about a method on this robot (the file's [studies.steps.claims]),
    each checked against the run."""
    lines = []
    for method, claim in claims.items():
        s = result["methods"].get(method)
        if s is None:
            continue
        sse = max(float(np.max(e)) for e in s["final_error_deg"])
        stated, measured, holds = [], [], []
        if "final_error_deg_at_least" in claim:
            stated.append(f"kept over {claim['final_error_deg_at_least']:g} deg of steady-state error")
            measured.append(f"ends within {sse:.2f} deg")
            holds.append(sse >= claim["final_error_deg_at_least"])
        if "control_rate_hz_at_most" in claim:
            stated.append(f"ran at most at {claim['control_rate_hz_at_most']:g} Hz")
            measured.append(f"runs at {s['control_rate_hz']:.0f} Hz")
            holds.append(s["control_rate_hz"] <= claim["control_rate_hz_at_most"])
        lines.append(f"- The paper's {METHOD_LABELS[method]} {' and '.join(stated)}; here it "
                     f"{' and '.join(measured)}" + (" — agrees." if all(holds) else f" — **disagrees**{SEE_MISMATCH}."))
    return lines


def _method_findings(result: dict, other: tuple[str, dict] | None) -> list[str]:
    """Per method: goals reached, worst final error, overshoot, the rate it sustains; with
    ``other`` (a robot's name and step result), the step time against that robot's."""
    lines = []
    for m, s in result["methods"].items():
        small = other[1]["methods"].get(m) if other else None
        ratio = (f", {s['step_time_ms']['median'] / small['step_time_ms']['median']:.1f}x its step on "
                 f"{other[0]}" if small else "")
        lines.append(f"- {METHOD_LABELS[m]}: reached {sum(s['reached'])}/{len(s['reached'])} goals (within "
                     f"{REACHED_DEG:g} deg over the last {WINDOW_S:g} s), "
                     f"worst final error {max(float(np.max(e)) for e in s['final_error_deg']):.2f} deg, "
                     f"mean rise {_mean(s['rise_s']):.3f} s, mean overshoot {_mean(s['overshoot_pct']):.1f} %, "
                     f"{s['control_rate_hz']:.0f} Hz sustained (median step {s['step_time_ms']['median']:.2f} ms"
                     f"{ratio}; the robot runs at {result['control_rate_robot_hz']:.0f} Hz).")
    if other and {"ts", "ct"} <= set(result["methods"]):
        ts, ct = (result["methods"][m]["step_time_ms"]["median"] for m in ("ts", "ct"))
        backends = {result["methods"][m]["backend"] for m in ("ts", "ct")}
        lines.append(f"- CT's step is {ts / ct:.1f}x faster than TS's here ({' and '.join(sorted(backends))} "
                     f"backend), with {len(result['joint_names'])} joints against {other[0]}'s "
                     f"{len(other[1]['joint_names'])}.")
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
    if "ts" in methods:
        ts_unstable = any(not variants[k]["methods"]["ts"]["stable"] for k in inertia)
        lines.append("- The paper found TS-MPC unstable under the +-100 % perturbation and FS/CT almost "
                     "unaffected: " + ("agrees for TS." if ts_unstable else
                                   f"**disagrees** — TS stayed stable here{SEE_MISMATCH}."))
    nominal = variants.get("inertia_x1")
    kd = next((v for k, v in variants.items() if k.startswith("kd_")), None)
    if nominal and kd:
        rows = []
        for m in methods:
            a, b = nominal["methods"][m], kd["methods"][m]
            rows.append(f"{METHOD_LABELS[m]}: rise {_mean(a['rise_s']):.3f} -> {_mean(b['rise_s']):.3f} s, "
                        f"settle {_mean(a['settle_s']):.3f} -> {_mean(b['settle_s']):.3f} s, "
                        f"overshoot {_mean(a['overshoot_pct']):.1f} -> {_mean(b['overshoot_pct']):.1f} %")
        lines.append(f"- {kd['label']} vs nominal (means over links): " + "; ".join(rows) + ". The paper: "
                     "overshoot and settling got worse for every method, rise time barely changed, TS did best.")
    return lines


def _peak_effort_ratio(robot, runs: dict) -> dict[str, float]:
    """Per method, the largest |Kp (qdes - q)| over its runs, as a multiple of the joint's URDF
    effort limit: how far past the limit an unbounded qdes asks the impedance controller to go."""
    return {m: max(float(np.max(np.abs(spring_torque(robot, r)) / robot.effort_limit))
                   for r in method_runs)
            for m, method_runs in runs.items()}


def step_study(run: DemoRun, robot, name: str, title: str | None = None, inputs: bool = False,
               plant: PlantChoice = PlantChoice(), methods=METHODS, tests=None,
               duration=None) -> tuple[dict, dict]:
    """``methods`` on the robot's step tests (default: the run's first ``tests`` of them, the run's
    duration) on the ``plant``: ``<name>.json`` and, with a title, ``<name>.png`` (with ``inputs``, the inputs
    against their bounds beside the angles). Returns (JSON result, runs per method)."""
    chosen = step_tests(robot)[:run.tests] if tests is None else tests
    runs = run_steps(robot, list(methods), chosen, run.duration if duration is None else duration,
                     progress=run.progress, plant=plant)
    result = {**steps_result(robot, runs, chosen), **plant.describe()}
    write_json(run.out / f"{name}.json", result)
    if title:
        plot_responses(robot, {m: r[0] for m, r in runs.items()}, run.out / f"{name}.png",
                       f"{robot.name}: {title}", inputs=inputs)
    return result, runs


def _figure(name: str, alt: str) -> list[str]:
    return [f"![{alt}]({name}.png)", ""]


def _motion(closed_loop) -> tuple:
    """(t, q, goal) of a closed-loop run, as a video draws it."""
    return closed_loop.t, closed_loop.q, closed_loop.q_goal


def _video(run: DemoRun, robot, motion, name: str, label: str, **options) -> list[str]:
    """``<name>.gif``, the motion (t, q, goals: runtime/video.py's frames) rendered, and its line
    in the report."""
    write_gif(frames(robot, *motion, label, **options), run.out / f"{name}.gif")
    return [f"The run as a video (the arm as capsules, its tip orange, the goal's tip green): "
            f"{label}.", "", f"![{label}]({name}.gif)", ""]


def generation_section(run: DemoRun) -> list[str]:
    """Every robot's C library generated and compiled up front where its folder does not fit."""
    built = []
    for name in sorted({n for names in run.robots.values() for n in names}):
        robot = load_robot(name)
        if folder_fits(robot):
            run.stamp(f"{name}: the C controllers in {default_folder(robot)} fit, not rebuilt")
            continue
        run.stamp(f"generating and compiling the C controllers of {name}")
        start = time.perf_counter()
        generate_robot(robot, reuse=True)
        built.append(f"{name} {time.perf_counter() - start:.0f} s")
    return ["# linmpc: reproduction of Terry, Rupert, Killpack 2017", "",
            "Generated by `make demo` (`linmpc demo --out results`). Every closed loop runs the "
            "generated C controllers of `generated/<robot>/`"
            + (f" (generated and compiled this run: {', '.join(built)})" if built else "")
            + "; the robustness sweep's perturbed models run the same library with their masses, "
            "inertias and Kd as run-time parameters, an input-bounded variant a library of its "
            "own (its bounds shape the code). The compute-time table names the backend and "
            "solver that ran each. All times are wall-clock on the machine that ran this. "
            "The robots and what the paper published for each are the robot files' "
            "(`robots/<robot>/robot.toml`, [studies]).", "",
            "Actuator work (the paper's future work, energy) in the step tables: the integral over "
            "a test of the sum over joints of |tau qd|, tau the actuation model's joint torque, "
            "Kp (qdes - q) - Kd qd for the impedance arms; for a pneumatic arm the chambers' torque "
            "less the joint's stiffness and damping (the paper gives no chamber volume model, so "
            "this is the mechanical work at the joint, not the pneumatic energy).", ""]


def accuracy_section(run: DemoRun) -> list[str]:
    lines = ["## Model accuracy (Sec. V, Fig. 3)", ""]
    for name in run.robots["accuracy"]:
        run.stamp(f"accuracy: {name}")
        robot = load_robot(name)
        study = accuracy.run_accuracy_study(robot, progress=run.progress)
        result = study.to_json()
        bound = error_bounds.run_error_bounds(study, progress=run.progress)
        result["error_bounds"] = bound.to_json()
        sweep, bounds_figure = error_bounds.plot_study(study, result, bound, run.out / f"accuracy_{name}.png")
        write_json(run.out / f"accuracy_{name}.json", result)
        lines += [f"### {name}", "", accuracy.format_table(result), "",
                  f"![{name} accuracy](accuracy_{name}.png)", "",
                  f"![{name} error against horizon length]({sweep.name})", "",
                  "A bound on each prediction's error from the plant's derivatives along the "
                  "path it took (docs/studies.md, error bounds), checked on every sample:", "",
                  error_bounds.format_table(result["error_bounds"]), "",
                  f"![{name} error bounds]({bounds_figure.name})", ""]
    return lines


def _effort_bounds_lines(run: DemoRun, robot, runs: dict) -> list[str]:
    run.stamp(f"step tests: {robot.name} with the URDF effort limit")
    peak = _peak_effort_ratio(robot, runs)
    name = f"steps_{robot.name}_effort_bounded"
    result, _ = step_study(run, with_input_bounds(robot, "effort"), name,
                           "|Kp (qdes - q)| within the URDF effort limit", inputs=True)
    run.step_results[f"{robot.name}, effort-bounded"] = result
    return ["### Within the URDF effort limit", "",
            "Unbounded, the largest spring torque |Kp (qdes - q)| the MPC asks for is "
            + ", ".join(f"{METHOD_LABELS[m]} {r:.0f}x" for m, r in peak.items())
            + f" the URDF's effort limit ({_values(robot.effort_limit, 'N*m')}). With qdes bounded so "
            "Kp (qdes - q) stays within it (`--input-bounds effort`):", "",
            _table(result, robot), "", *_figure(name, f"{robot.name} effort-bounded")]


def _real_limits_lines(run: DemoRun, robot) -> list[str]:
    run.stamp(f"step tests: {robot.name} against a plant with the arm's real limits")
    limited = PlantChoice(real_limits=True)
    unbounded, _ = step_study(run, robot, f"steps_{robot.name}_real_limits", plant=limited)
    bounded, _ = step_study(run, with_input_bounds(robot, "torque"),
                            f"steps_{robot.name}_real_limits_torque_bounded", plant=limited)
    bounds = MpcSettings.from_robot(robot, "ts").input_bounds
    return ["### Against a plant with the arm's real limits", "",
            f"The plant clamps the actuator torque at the URDF effort limits ({_values(robot.effort_limit, 'N*m')}) "
            f"and adds the URDF's joint damping ({_values(robot.pinocchio_model.damping, 'N*m*s/rad')}), "
            f"which the model has neither of. The MPC as its file sets it (`input_bounds = \"{bounds}\"`; "
            f"goals reached: {_reached(unbounded)}):", "",
            _table(unbounded, robot), "",
            "The MPC with the stage-wise torque bound |Kp (qdes_k - q_k) - Kd qd_k| <= the effort "
            f"limit (`input_bounds = \"torque\"`; goals reached: {_reached(bounded)}):", "",
            _table(bounded, robot), ""]


def _mujoco_plant_lines(run: DemoRun, robot, runs: dict) -> list[str]:
    """The step tests again on MuJoCo's plant: as it is (the same runs as on linmpc's plant, to
    the difference shown), and with everything the URDF adds (the MPC as the file sets it)."""
    run.stamp(f"step tests: {robot.name} on the MuJoCo plant")
    plain = PlantChoice("mujoco")
    everything = PlantChoice("mujoco", True, tuple(MujocoPlant.OPTIONS))
    on_mujoco, mujoco_runs = step_study(run, robot, f"steps_{robot.name}_mujoco", plant=plain)
    full, _ = step_study(run, robot, f"steps_{robot.name}_mujoco_everything", plant=everything)
    ours = run.step_results[robot.name]["methods"]
    rows = ["| method | reached, linmpc plant | reached, MuJoCo | largest difference of q between "
            f"the plants (deg) | reached, {everything.label} |",
            "|---|---:|---:|---:|---:|"]
    for method, s in on_mujoco["methods"].items():
        difference = max(float(np.max(np.abs(np.rad2deg(a.q - b.q))))
                         for a, b in zip(runs[method], mujoco_runs[method]))
        rows.append(f"| {METHOD_LABELS[method]} | {sum(ours[method]['reached'])}/{len(s['reached'])} | "
                    f"{sum(s['reached'])}/{len(s['reached'])} | {difference:.1e} | "
                    f"{sum(full['methods'][method]['reached'])}/{len(s['reached'])} |")
    return ["### On the MuJoCo plant", "",
            "The same step tests against MuJoCo's reading of the URDF (runtime/mujoco_plant.py; "
            "`linmpc steps --plant mujoco`), then with everything MuJoCo adds that the model leaves "
            "out: " + "; ".join(f"{name}: {text}" for name, text in
                               {"real limits": "the effort clamp and the URDF damping",
                                **MujocoPlant.OPTIONS}.items()) + ". The MPC as the file sets it "
            "(a robot whose file also lists real-limits shows above what the torque-bounded MPC "
            "does on a clamped plant).", "", *rows, ""]


def steps_section(run: DemoRun) -> list[str]:
    """Per robot: its step tests, what the paper published about them, and the variants its
    file asks for (effort-bounded, real limits)."""
    lines = []
    names = run.robots["steps"]
    compared = {step_settings(load_robot(name)).compare_with for name in names}
    for name in sorted(names, key=lambda n: n not in compared):   # a compared robot's run first
        robot = load_robot(name)
        settings = step_settings(robot)
        run.stamp(f"step tests: {name}" + (f" ({settings.paper})" if settings.paper else ""))
        figure = f"steps_{name}"
        result, runs = step_study(run, robot, figure, settings.title or "step tests",
                                  inputs=settings.plot_inputs)
        run.step_results[name] = result
        tests = step_tests(robot)[:run.tests]
        bounds = MpcSettings.from_robot(robot, "ts").input_bounds
        other = (settings.compare_with, run.step_results[settings.compare_with]) \
            if settings.compare_with in run.step_results else None
        lines += [f"## Step tests: {name}" + (f" ({settings.paper})" if settings.paper else ""), "",
                  f"{robot.description} (`robots/{name}/robot.toml`). Mean over {len(tests)} step "
                  "tests: " + "; ".join(f"{_degrees(t.start_deg)} -> {_degrees(t.goal_deg)} deg ({t.note})"
                                        for t in tests)
                  + f", {result['duration_s']:g} s each; inputs bounded as `input_bounds = \"{bounds}\"`.",
                  "", _table(result, robot), ""]
        if set(settings.table_i) & set(result["methods"]):
            lines += ["Against the paper's Table I:", "",
                      *_table_i_comparison(result, settings.table_i, robot), ""]
        lines += [*_method_findings(result, other), *_claim_findings(result, settings.claims),
                  *([f"- The paper: {settings.paper_says}"] if settings.paper_says else []), "",
                  *_figure(figure, f"{name} steps"),
                  *_video(run, robot, _motion(runs[VIDEO_METHOD][0]), f"{figure}_{VIDEO_METHOD}",
                          f"{name} {METHOD_LABELS[VIDEO_METHOD]}, {tests[0].note}")]
        if robot.actuation.input_limits:
            plot_planned_pressures(robot, {m: r[0] for m, r in runs.items()}, run.out / f"{figure}_plan.png")
            lines += ["Each method's plan where an applied pressure is at its bound: the pressures "
                      "stay within p_min and p_max over the whole horizon and the last "
                      f"{MpcSettings.from_robot(robot, 'ts').hold_last} inputs repeat the one before "
                      "(Eq. 40):", "", *_figure(f"{figure}_plan", f"{name} plan")]
        if name in run.robots["effort-bounds"]:
            lines += _effort_bounds_lines(run, robot, runs)
        if name in run.robots["real-limits"]:
            lines += _real_limits_lines(run, robot)
        if name in run.robots["mujoco-plant"]:
            lines += _mujoco_plant_lines(run, robot, runs)
    return lines


def nmpc_section(run: DemoRun) -> list[str]:
    """The nonlinear MPC baseline beside the linearized MPCs on each robot's first step test,
    ``nmpc_duration`` s (the baseline's solves take most of the demo's time otherwise):
    ``steps_<robot>_nmpc.{json,png}`` and the report's lines."""
    lines = []
    for name in run.robots["nmpc"] if run.nmpc_duration else ():
        run.stamp(f"nonlinear MPC baseline: {name}, first step test")
        robot = load_robot(name)
        test = step_tests(robot)[0]
        figure = f"steps_{name}_nmpc"
        result, _ = step_study(run, robot, figure, f"the linearized MPCs and the nonlinear MPC ({test.note})",
                               methods=[*METHODS, "nmpc"], tests=[test], duration=run.nmpc_duration)
        s = result["methods"]["nmpc"]
        gaps = [f"{METHOD_LABELS[m]} {_mean(o['rise_s']) - _mean(s['rise_s']):+.3f} s rise, "
                f"{_mean(o['overshoot_pct']) - _mean(s['overshoot_pct']):+.1f} % overshoot, "
                f"{float(np.sum(o['work_j']) - np.sum(s['work_j'])):+.2f} J"
                for m, o in ((m, result["methods"][m]) for m in METHODS)]
        lines += [f"## Nonlinear MPC baseline: {name}", "",
                  f"TS's problem (cost, horizon of {MpcSettings.from_robot(robot, 'ts').horizon} steps, hold, "
                  "input bounds) on the nonlinear model itself: multiple shooting with the plant's "
                  "zero-order-hold RK4, solved by IPOPT (Gauss-Newton Hessian) through CasADi's nlpsol in Python (backend "
                  f"`{s['backend']}`), warm-started from the shifted last solution; beside it the "
                  f"linearized MPCs on the same test ({test.note}, {run.nmpc_duration:g} s). The baseline is the "
                  "upper bound on control quality, not a real-time controller: its median step took "
                  f"{s['step_time_ms']['median']:.0f} ms against the robot's {1e3 * robot.dt:.2f} ms period.", "",
                  _table(result, robot), "",
                  "Each linearization against the baseline (mean over links of rise and overshoot, "
                  "summed actuator work): " + "; ".join(gaps) + ".", "",
                  timing_table([(name, result)]), "", *_figure(figure, f"{name} nonlinear MPC")]
    return lines


def robustness_section(run: DemoRun) -> list[str]:
    lines = []
    for name in run.robots["robustness"]:
        run.stamp(f"robustness: {name} (Sec. VII, Fig. 5)")
        robot = load_robot(name)
        result, runs = run_robustness(robot, METHODS, progress=run.progress, scales=run.inertia_scales,
                                      tests=step_tests(robot)[:run.tests], duration=run.duration)
        write_json(run.out / f"robustness_{name}.json", result)
        metrics_figure = plot_robustness(robot, result, runs, run.out / f"robustness_{name}.png")
        lines += [f"## Robustness: {name} (Sec. VII, Fig. 5)", "",
                  f"Inputs bounded as `input_bounds = \"{MpcSettings.from_robot(robot, 'ts').input_bounds}\"`. "
                  "Controller model's masses and inertias scaled (the paper's +-100 % read as "
                  f"x{min(run.inertia_scales):g} .. x{max(run.inertia_scales):g}: -100 % would be "
                  "massless) and, separately, its Kd scaled; the plant stays nominal.", "",
                  robustness_table(result), "", *_robustness_findings(result), "",
                  f"![metrics against the perturbation]({metrics_figure.name})", "",
                  *_figure(f"robustness_{name}", "Kd scaled")]
    return lines


def mismatch_section(run: DemoRun) -> list[str]:
    """Per robot: the mismatch sweep on its first step test, and what it says of the paper's
    hardware results (the robot file's claims and Table I)."""
    if not run.robots["mismatch"]:
        return []
    lines = ["## What the model leaves out (the paper's hardware results)", "",
             "The paper's robots had what a simulation of their model leaves out; here each effect "
             "is added to the plant or the loop alone at three magnitudes, and all together, for "
             "every method without and with the disturbance observer (offset-free MPC, told the "
             "loop's delay; "
             "`linmpc mismatch ROBOT`, docs/studies.md). The findings are without the observer, "
             "as the paper ran.", ""]
    for name in run.robots["mismatch"]:
        run.stamp(f"mismatch: {name}")
        robot = load_robot(name)
        settings = step_settings(robot)
        with Executor(1) as executor:
            result = mismatch.run_mismatch(robot, METHODS, executor, mismatch.effects_for(robot),
                                           step_tests(robot)[:MISMATCH_TESTS], run.duration)
        write_json(run.out / f"mismatch_{name}.json", result)
        mismatch.plot_mismatch(result, run.out / f"mismatch_{name}.png")
        lines += [f"### {name}", "", mismatch.mismatch_table(result), "",
                  *mismatch.paper_findings(result, settings.claims, settings.table_i), "",
                  *_figure(f"mismatch_{name}", f"{name} mismatch")]
    return lines


def poses_section(run: DemoRun) -> list[str]:
    lines = []
    for name in run.robots["poses"] if run.poses_duration else ():
        run.stamp(f"pose to pose: {name} (Sec. VIII-A, Figs. 6-7)")
        robot = load_robot(name)
        result, series, runs = poses.run_poses(robot, methods_for(robot), run.poses_duration, run.progress)
        write_json(run.out / f"poses_{name}.json", result)
        poses.plot_poses(result, series, run.out / f"poses_{name}.png")
        lines += [f"## Pose to pose: {name} (Sec. VIII-A, Figs. 6-7)", "",
                  f"The {result['frame']} frame from rest at each pose to the next, joint goals by "
                  "inverse kinematics of the poses (position and orientation; damped least squares "
                  "from the start pose), against the nonlinear plant, "
                  f"{run.poses_duration:g} s a move. The paper's Fig. 6 shows its poses only as "
                  f"photographs; these are the robot file's ([studies.poses] says how they were chosen). "
                  + poses.poses_description(result), "",
                  poses.poses_table(result), ""]
        if "cartesian" in methods_for(robot):
            lines += ["Cartesian-MPC is the Cartesian-position MPC of the paper's reference [2], "
                      "which its Fig. 7 compares with CT-MPC: FS's model, its cost on the end "
                      "effector's position only (linearized by the position Jacobian at the measured "
                      "state), the arm's other freedoms left to the velocity and input-rate weights. "
                      "It brings the position to the goal and leaves the orientation where the move "
                      "takes it; the joint-space MPCs (TS, FS, CT) drive both to zero, since the "
                      "joint goal fixes the whole pose, which is the paper's point that CT \"has the "
                      "potential\" to control orientation.", ""]
        lines += [*_figure(f"poses_{name}", f"{name} pose to pose"),
                  *_video(run, robot, _motion(runs[VIDEO_METHOD][0]), f"poses_{name}_{VIDEO_METHOD}",
                          f"{name} {METHOD_LABELS[VIDEO_METHOD]}, {result['moves'][0]['from']} -> "
                          f"{result['moves'][0]['to']}")]
    return lines


def payload_section(run: DemoRun) -> list[str]:
    if not run.robots["payload"]:
        return []
    lines = ["## Payload pick-up (future work)", "",
             "The arm steps to a goal, picks up a payload there and steps on; the controller's "
             "model ignores the payload (nominal), is told it at the pick-up (told), or "
             "estimates its mass from the one-step prediction error by recursive least squares "
             f"(estimated; forgetting factor {payload.FORGETTING}). All through the compiled C, "
             "the payload a run-time parameter. Reached: within "
             f"{REACHED_DEG:g} deg over the last {WINDOW_S:g} s.", ""]
    for name in run.robots["payload"]:
        run.stamp(f"payload pick-up: {name}")
        robot = load_robot(name)
        result, runs = payload.run_payload_study(robot, progress=run.progress)
        write_json(run.out / f"payload_{name}.json", result)
        payload.plot_payload(robot, runs, run.out / f"payload_{name}.png")
        told = runs[(VIDEO_METHOD, "told")]
        goals = np.vstack([told.q_goal, told.q_goal[-1:]])        # one goal per sample
        lines += [f"### {name}: {result['payload_kg']:g} kg at {result['payload_com_m']} m in the "
                  "last joint's frame", "", payload.payload_table(result), "",
                  *_figure(f"payload_{name}", f"payload {name}"),
                  *_video(run, robot, (told.t, told.q, goals), f"payload_{name}_{VIDEO_METHOD}",
                          f"{name} {METHOD_LABELS[VIDEO_METHOD]}, payload told at the pick-up "
                          "(brown: the payload)", payload=(result["payload_com_m"], told.t[told.pick_step]))]
    return lines


def tuning_section(run: DemoRun) -> list[str]:
    if not run.robots["tune-study"]:
        return []
    run.stamp("tuning study")
    from .studies.tune import plot_tuning_study, run_tuning_study, tuning_study_report
    with Executor(run.tune_jobs) as executor:
        study = run_tuning_study(executor, run.tune_trials, run.tune_sensitivity_samples, run.tune_trials,
                                 robots=run.robots["tune-study"], progress=run.progress)
    write_json(run.out / "tune_study.json", study)
    plot_tuning_study(study, run.out / "tune_study.png")
    return ["## Tuning study (is CT easier to tune?)", "",
            f"The paper's claim that CT is easier to tune than TS and FS, measured on a short "
            f"budget of {run.tune_trials} trials per method (`make tune` runs 100; `linmpc tune "
            "ROBOT --method ct` tunes one method and writes its weights into the robot file).", "",
            *tuning_study_report(study, "tune_study.png"), ""]


def compute_time_section(run: DemoRun) -> list[str]:
    return ["## Compute time per control step", "",
            "The generated C step's own time (the library's CLOCK_MONOTONIC, `info.step_s`: QP "
            "data, solver update and solve, checks and copies), over every step of the closed "
            "loops above.", "",
            timing_table(list(run.step_results.items())), "",
            f"The whole demo took {time.perf_counter() - run.started:.0f} s.", ""]


SECTIONS = (generation_section, accuracy_section, steps_section, nmpc_section, robustness_section,
            mismatch_section, poses_section, payload_section, tuning_section, compute_time_section)
# Between the first (which builds the libraries the others run) and the last (which reads every
# step result), the sections read nothing of each other and write files of their own: they run
# in parallel, one per process.
PARALLEL_SECTIONS = SECTIONS[1:-1]

_worker_progress = None      # in a worker process: the queue its progress lines go to


def _send_progress_to(queue) -> None:
    global _worker_progress
    _worker_progress = queue


def _section_in_worker(section: Callable[[DemoRun], list[str]], run: DemoRun) -> tuple[list[str], dict]:
    """A section run in a worker process: its report lines and the step results it recorded."""
    run.progress = _worker_progress.put
    return section(run), run.step_results


def _forward(queue, progress: Callable[[str], None]) -> None:
    """The workers' progress lines to ``progress``, until None."""
    for line in iter(queue.get, None):
        progress(line)


def _parallel_sections(run: DemoRun, jobs: int) -> list[list[str]]:
    """PARALLEL_SECTIONS' lines, in their order, from ``jobs`` processes (1: this one); their
    step results merged into ``run``, their progress lines passed on as they come."""
    if jobs == 1:
        return [section(run) for section in PARALLEL_SECTIONS]
    context = multiprocessing.get_context("spawn")      # a fresh interpreter: no forked threads
    queue = context.SimpleQueue()
    forwarder = threading.Thread(target=_forward, args=(queue, run.progress), daemon=True)
    forwarder.start()
    try:
        with ProcessPoolExecutor(jobs, mp_context=context, initializer=_send_progress_to,
                                 initargs=(queue,)) as pool:
            futures = [pool.submit(_section_in_worker, section, replace(run, progress=None))
                       for section in PARALLEL_SECTIONS]
            results = [future.result() for future in futures]
    finally:
        queue.put(None)
        forwarder.join()
    for _, step_results in results:
        run.step_results.update(step_results)
    return [lines for lines, _ in results]


def run_demo(out: Path, progress: Callable[[str], None] = lambda line: None, robots: dict | None = None,
             tests=None, duration=None, inertia_scales=INERTIA_SCALES, tune_trials=TUNE_TRIALS,
             tune_sensitivity_samples=TUNE_SENSITIVITY_SAMPLES, tune_jobs=TUNE_JOBS,
             nmpc_duration: float | None = NMPC_DURATION_S,
             poses_duration: float | None = poses.DURATION_S, jobs: int | None = None) -> Path:
    """Every section into ``out``; returns the report's path. The defaults are `make demo`'s; the
    others make a smaller demo: ``robots`` (study -> robot names, over the robot files' choice
    for the studies it names), the first ``tests`` step tests per robot, ``duration`` s per test
    (None: the robot file's), the robustness sweep's scales, the tuning study's trials per method
    (also its Table I fit), sensitivity samples and processes (its step tests are always the
    robots' own), the nonlinear MPC baseline's run (``nmpc_duration`` s; None: none) and the
    pose-to-pose moves (``poses_duration`` s each; None: none); ``jobs`` processes run the
    sections between the first and the last (default: one per core this process may use)."""
    jobs = len(os.sched_getaffinity(0)) if jobs is None else jobs
    if jobs < 1:
        raise ValueError(f"jobs must be at least 1, got {jobs}")
    robots = robots or {}
    unknown = set(robots) - set(DEMO_STUDIES)
    if unknown:
        raise ValueError(f"no demo study {', '.join(sorted(unknown))}; they are {', '.join(DEMO_STUDIES)}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    chosen = {study: tuple(robots[study]) if study in robots else robots_for(study) for study in DEMO_STUDIES}
    for study in ("effort-bounds", "real-limits", "mujoco-plant"):       # the step tests' variants
        for name in set(chosen[study]) - set(chosen["steps"]):
            progress(f"[demo] {name}: its file lists {study} but not steps, whose variant it is; skipped")
    run = DemoRun(out, progress, chosen,
                  tests, duration, tuple(inertia_scales), tune_trials, tune_sensitivity_samples, tune_jobs,
                  nmpc_duration, poses_duration)
    first, last = SECTIONS[0], SECTIONS[-1]
    sections = [first(run), *_parallel_sections(run, min(jobs, len(PARALLEL_SECTIONS))), last(run)]
    report = [line for lines in sections for line in lines]
    path = out / "report.md"
    path.write_text("\n".join(report))
    return path
