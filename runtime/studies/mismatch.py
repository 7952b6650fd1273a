"""``linmpc mismatch ROBOT``: which of what the model leaves out each method keeps working under.

Every effect of runtime/loop_effects.py's EFFECTS that applies to the robot (friction in the
plant, a delay, a lag of the command, sensor noise and quantization of the angles and the
pressures, a pneumatic arm's pressure-dependent stiffness, heavier links and actuation gains off
in the plant only), one at a time at each of its magnitudes and all together at their second,
for every method, with the disturbance observer off and on (offset-free MPC, at
OBSERVER_GAIN, told the loop's delay: the C step's delay compensation): each case runs the
robot file's step tests, as tasks through the joblib/Dask layer (runtime/parallel.py). Per case
the worst over the tests of the error at the end and over the last 0.2 s, the overshoot, the
goals reached, the held (failed or time-limited) steps and whether a run diverged.
"""
from __future__ import annotations

from dataclasses import dataclass

import click
import numpy as np

from linmpc.codegen.parameters import INPUT_DELAY
from linmpc.codegen.robot import Robot

from ..cli_types import POSITIVE, ROBOT, json_option, methods_option, plot_option, progress, write_outputs
from ..loop_effects import (ACTUATION_SCALE, EFFECTS, EFFECTS_BY_NAME, LOOP, PLANT_CHANGE, PLANT_OPTION,
                            Effect, LoopEffects)
from ..parallel import Executor, executor_options
from ..plants import PlantChoice
from .steps import check_methods_available, duration_for, step_tests
from .style import METHOD_COLORS, METHOD_LABELS, pyplot, save_figure

# The observer's gain: at 0.3 CT's estimate follows the heavier links' inertial torque of a
# step's transient, and CT (its coupling frozen) is still 0.2-1.6 deg off at the end of a test;
# at 0.1 every method under 1x friction and 1.3x mass and inertia ends within 0.033 deg (12 s runs).
OBSERVER_GAIN = 0.1
COMBINED = "combined"


@dataclass(frozen=True)
class Case:
    effect: str                   # an EFFECTS name, "none", or COMBINED
    magnitude: float | None       # None for COMBINED
    method: str
    observer: bool
    settings: tuple = ()          # (effect, magnitude) of each effect the case applies

    def magnitudes(self) -> dict[str, float]:
        return dict(self.settings)


def case_run(case: Case, robot: Robot) -> dict:
    """What a case's tasks on ``robot`` are made with: the plant and its robot's changes, the
    loop's effects, the controller's parameters; each effect's magnitude where the effect says
    it enters."""
    into = {LOOP: {}, PLANT_OPTION: {}, PLANT_CHANGE: {}}
    for name, magnitude in case.settings:
        effect = EFFECTS_BY_NAME[name]
        if effect.enters == ACTUATION_SCALE:
            into[PLANT_CHANGE].update({gain: magnitude * robot.actuation.values[gain]
                                       for gain in robot.actuation.gains})
        else:
            into[effect.enters].update(dict.fromkeys(effect.keys, magnitude))
    return {"plant": PlantChoice(options=tuple(f"{key}={m:g}" for key, m in into[PLANT_OPTION].items())),
            "plant_changes": into[PLANT_CHANGE] or None,
            "effects": LoopEffects(**into[LOOP]),
            "params": {"disturbance_observer_gain": OBSERVER_GAIN,
                       INPUT_DELAY: into[LOOP].get("delay_periods", 0)} if case.observer else None}


def effects_for(robot: Robot) -> list[Effect]:
    """The effects that apply to ``robot`` (the pressures' noise and stiffness: an arm with
    pressure chambers)."""
    return [e for e in EFFECTS if e.applies(robot)]


def cases(methods, effects: list[Effect]) -> list[Case]:
    """The ideal loop, each effect at each of its other magnitudes, and all of them together."""
    out = []
    for method in methods:
        for observer in (False, True):
            out.append(Case("none", 0.0, method, observer))
            for effect in effects:
                out += [Case(effect.name, float(m), method, observer, ((effect.name, float(m)),))
                        for m in effect.magnitudes[1:]]
            if len(effects) > 1:
                out.append(Case(COMBINED, None, method, observer,
                                tuple((effect.name, float(effect.magnitudes[1])) for effect in effects)))
    return out


def run_mismatch(robot: Robot, methods, executor: Executor, effects: list[Effect], tests=None,
                 duration=None) -> dict:
    from .step_tasks import ensure_generated, run_step_task, step_tasks
    tests = tests if tests is not None else step_tests(robot)
    duration = duration if duration is not None else duration_for(robot)
    ensure_generated(robot)
    chosen = cases(methods, effects)
    tasks = [task for case in chosen
             for task in step_tasks(robot, case.method, tests, duration, **case_run(case, robot))]
    outcomes = executor.map(run_step_task, tasks, bar=f"mismatch {robot.name}")
    rows = []
    for index, case in enumerate(chosen):
        runs = outcomes[index * len(tests):(index + 1) * len(tests)]
        rows.append({"effect": case.effect, "magnitude": case.magnitude, "method": case.method,
                     "observer": case.observer,
                     "final_error_deg": max(r["final_error_deg"] for r in runs),
                     "end_error_deg": max(r["end_error_deg"] for r in runs),
                     "overshoot_pct": max(float(np.nanmax(r["overshoot_pct"])) for r in runs),
                     "reached": sum(r["reached"] for r in runs), "tests": len(runs),
                     "held_steps": sum(r["held_steps"] for r in runs),
                     "diverged": any(r["diverged"] for r in runs)})
    return {"robot": robot.name, "joint_names": robot.joint_names, "dt_s": robot.dt,
            "duration_s": duration, "tests": len(tests), "observer_gain": OBSERVER_GAIN,
            "effects": [{"name": e.name, "unit": e.unit, "magnitudes": list(e.magnitudes),
                         "source": e.source, "enters": e.enters} for e in effects],
            "combined": {e.name: e.magnitudes[1] for e in effects}, "rows": rows}


def mismatch_table(result: dict) -> str:
    units = {e["name"]: e["unit"] for e in result["effects"]}
    lines = [f"Worst over {result['tests']} step tests; observer: offset-free MPC, gain "
             f"{result['observer_gain']:g}, told the loop's delay. Error at the end (deg) / over the "
             "last 0.2 s (deg), reached goals, held steps.", "",
             "| effect | magnitude | method | observer off | observer on |", "|---|---|---|---|---|"]
    by_key = {(r["effect"], r["magnitude"], r["method"], r["observer"]): r for r in result["rows"]}

    def cell(r):
        if r["diverged"]:
            return "**diverged**"
        return (f"{r['final_error_deg']:.3f} / {r['end_error_deg']:.3f}, {r['reached']}/{r['tests']}, "
                f"{r['held_steps']}")
    for (effect, magnitude, method, observer), r in by_key.items():
        if observer:
            continue
        label = "all, each at its second" if effect == COMBINED else (
            "none" if effect == "none" else f"{magnitude:g} {units[effect]}")
        lines.append(f"| {effect} | {label} | {METHOD_LABELS[method]} | {cell(r)} | "
                     f"{cell(by_key[(effect, magnitude, method, True)])} |")
    return "\n".join(lines)


def _case_label(row: dict, units: dict) -> str:
    if row["effect"] == COMBINED:
        return "all effects together"
    return f"{row['effect']} {row['magnitude']:g} {units[row['effect']]}"


def paper_findings(result: dict, claims: dict, table_i: dict) -> list[str]:
    """What the sweep says of the paper's hardware results, observer off (the paper had none):
    per method the case that leaves it furthest from its goals and those it diverges under;
    whether any case reproduces a statement of the robot file's ``claims`` (a steady-state
    error of at least ...) or a Table I overshoot (``table_i``, the paper's per-link values)."""
    units = {e["name"]: e["unit"] for e in result["effects"]}
    rows = [r for r in result["rows"] if not r["observer"] and r["effect"] != "none"]
    methods = list(dict.fromkeys(r["method"] for r in rows))
    lines = []
    for method in methods:
        own = [r for r in rows if r["method"] == method]
        settled = [r for r in own if not r["diverged"]]
        worst = max(settled, key=lambda r: r["end_error_deg"], default=None)
        diverged = [_case_label(r, units) for r in own if r["diverged"]]
        lines.append(f"- {METHOD_LABELS[method]}: "
                     + (f"furthest from its goals under {_case_label(worst, units)} "
                        f"({worst['end_error_deg']:.2f} deg over the last 0.2 s, "
                        f"{worst['reached']}/{worst['tests']} reached)" if worst else "no case settled")
                     + (f"; diverged under {', '.join(diverged)}" if diverged else "; diverged under none")
                     + ".")
    for method, claim in claims.items():
        least = claim.get("final_error_deg_at_least")
        own = [r for r in rows if r["method"] == method and not r["diverged"]]
        if least is None or not own:
            continue
        hits = [r for r in own if r["final_error_deg"] >= least]
        worst = max(own, key=lambda r: r["final_error_deg"])
        lines.append(f"- The paper's {METHOD_LABELS[method]} kept over {least:g} deg of steady-state "
                     "error on the real robot: "
                     + (f"reproduced here by {', '.join(_case_label(r, units) for r in hits)}." if hits else
                        f"no effect swept leaves it that far; the furthest, {_case_label(worst, units)}, "
                        f"ends {worst['final_error_deg']:.2f} deg short."))
    by_case = {}
    for r in rows:
        by_case.setdefault((r["effect"], r["magnitude"]), {})[r["method"]] = r
    for method, metrics in table_i.items():
        paper = max(metrics.get("overshoot_pct", ()), default=None)
        # an overshoot on the way to a goal, not the swing of a loop that never settles
        own = [r for r in rows if r["method"] == method and r["reached"] == r["tests"]]
        if paper is None or not own:
            continue
        most = max(own, key=lambda r: r["overshoot_pct"])
        others = by_case[(most["effect"], most["magnitude"])]
        beside = ", ".join(f"{METHOD_LABELS[m]} {r['overshoot_pct']:.1f} %" for m, r in others.items() if m != method)
        lines.append(f"- Table I's largest {METHOD_LABELS[method]} overshoot is {paper:g} %; the "
                     f"largest here where it reaches every goal, under {_case_label(most, units)}, is "
                     f"{most['overshoot_pct']:.1f} % ({beside})"
                     + (": reproduced." if most["overshoot_pct"] >= paper else ": not reproduced."))
    split = []
    for case in by_case.values():
        reach = [m for m, r in case.items() if r["reached"] == r["tests"]]
        miss = [m for m in case if m not in reach]
        if reach and miss:
            split.append(f"{_case_label(next(iter(case.values())), units)} "
                         f"(every goal reached by {', '.join(METHOD_LABELS[m] for m in reach)}, "
                         f"not by {', '.join(METHOD_LABELS[m] for m in miss)})")
    lines.append("- Where the methods part: " + ("; ".join(split) if split else "nowhere: under every case "
                                                 "they all reach their goals or all miss") + ".")
    return lines


def plot_mismatch(result: dict, path) -> None:
    """One panel per effect: the worst error over the last 0.2 s against the magnitude, a line per
    method, dashed with the observer."""
    plt = pyplot()
    effects = result["effects"]
    columns = min(3, len(effects))
    rows_of_panels = -(-len(effects) // columns)
    fig, axes = plt.subplots(rows_of_panels, columns, figsize=(3.6 * columns, 3.0 * rows_of_panels),
                             squeeze=False)
    for ax in axes.flat[len(effects):]:
        ax.set_visible(False)
    methods = list(dict.fromkeys(r["method"] for r in result["rows"]))
    for ax, effect in zip(axes.flat, effects):
        for method in methods:
            for observer, style in ((False, "-"), (True, "--")):
                none = next(r for r in result["rows"] if r["effect"] == "none"
                            and r["method"] == method and r["observer"] == observer)
                rows = [none] + [r for r in result["rows"] if r["effect"] == effect["name"]
                                 and r["method"] == method and r["observer"] == observer]
                x = [effect["magnitudes"][0]] + [r["magnitude"] for r in rows[1:]]
                y = [np.inf if r["diverged"] else max(r["end_error_deg"], 1e-4) for r in rows]
                ax.semilogy(x, y, style, marker="o", ms=3, color=METHOD_COLORS[method],
                            label=f"{METHOD_LABELS[method]}{', observer' if observer else ''}")
        ax.set_xlabel(f"{effect['name']} ({effect['unit']})", fontsize=7)
        ax.axhline(1.0, color="k", lw=0.6, ls=":")
    for row in axes:
        row[0].set_ylabel("worst |q - goal|, last 0.2 s (deg)", fontsize=7)
    axes.flat[len(effects) - 1].legend(fontsize=6)
    fig.suptitle(f"{result['robot']}: what the model leaves out (dotted: 1 deg, the reach tolerance)")
    save_figure(fig, path)


@click.command("mismatch")
@click.argument("robot", type=ROBOT)
@methods_option
@click.option("--effects", "effect_names", default=None, metavar="NAMES",
              help="Comma-separated effects [default: all that apply to the robot: "
                   + ", ".join(e.name for e in EFFECTS) + "].")
@click.option("--tests", "test_count", type=click.IntRange(min=1), default=None,
              help="The first this many of the robot file's step tests [default: all].")
@click.option("--duration", type=POSITIVE, default=None,
              help="Simulated time per test, s [default: the robot file's].")
@executor_options
@json_option("Write every case's metrics, the effects' magnitudes and sources here.")
@plot_option("PNG: the error against each effect's magnitude, a line per method.")
def mismatch_command(robot, methods, effect_names, test_count, duration, jobs, dask_address,
                     json_file, plot_file):
    """What the model leaves out, swept: every effect one at a time and all together, every
    method with and without offset-free MPC (told the loop's delay), on the step tests."""
    check_methods_available(robot, methods)
    names = [n.strip() for n in effect_names.split(",") if n.strip()] if effect_names else None
    unknown = [n for n in names or () if n not in EFFECTS_BY_NAME]
    if unknown:
        raise click.BadParameter(f"no effect {', '.join(unknown)}; the effects are "
                                 f"{', '.join(EFFECTS_BY_NAME)}", param_hint="--effects")
    applicable = effects_for(robot)
    refused = [n for n in names or () if EFFECTS_BY_NAME[n] not in applicable]
    if refused:
        raise click.BadParameter(f"{', '.join(refused)} does not apply to {robot.name}; its effects are "
                                 f"{', '.join(e.name for e in applicable)}", param_hint="--effects")
    effects = [EFFECTS_BY_NAME[name] for name in names] if names else applicable
    tests = step_tests(robot)[:test_count] if test_count else None
    with Executor(jobs, dask_address) as executor:
        progress(f"[mismatch] {robot.name}: {len(effects)} effects, {len(methods)} methods on {executor.where}")
        result = run_mismatch(robot, methods, executor, effects, tests, duration)
    click.echo(mismatch_table(result))
    write_outputs(result, json_file, plot_file, lambda path: plot_mismatch(result, path))
