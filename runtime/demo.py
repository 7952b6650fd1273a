"""`make demo`: the study, written to a results folder as a Markdown report, PNGs and JSON."""
from __future__ import annotations

import json
from pathlib import Path

import click
import numpy as np

from .open_loop import plot_step_response, step_response
from .robot import load_robot

DEMO_ROBOTS = ("baxter", "baxter7", "nightcrawler")


def run_demo(out: Path) -> None:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    lines = ["# linmpc results", "", "## Open-loop step responses (no controller)", "",
             "| robot | joint | target (deg) | final (deg) | peak overshoot (%) |",
             "|---|---|---|---|---|"]
    summary = {}
    for name in DEMO_ROBOTS:
        click.echo(f"[demo] open-loop step response: {name}")
        robot = load_robot(name)
        result = step_response(robot, 20.0, 3.0)
        plot_step_response(robot, result, out / f"{name}_open_loop.png")
        q0 = robot.q_start
        rows = []
        for i, joint in enumerate(robot.joint_names):
            travel = result["target"][i] - q0[i]
            peak = np.max((result["q"][:, i] - q0[i]) / travel) if travel else 0.0
            rows.append({"joint": joint, "target_deg": float(np.rad2deg(result["target"][i])),
                         "final_deg": float(np.rad2deg(result["q"][-1, i])),
                         "overshoot_pct": float(100 * (peak - 1))})
            lines.append(f"| {name} | {joint} | {rows[-1]['target_deg']:.1f} | "
                         f"{rows[-1]['final_deg']:.1f} | {rows[-1]['overshoot_pct']:.0f} |")
        lines.append("")
        lines.append(f"![{name}]({name}_open_loop.png)")
        lines.append("")
        summary[name] = rows
    (out / "open_loop.json").write_text(json.dumps(summary, indent=2))
    (out / "report.md").write_text("\n".join(lines) + "\n")
    click.echo(f"[demo] wrote {out / 'report.md'}")
