"""The benchmark's report: the Markdown tables, and what is missing from a result."""
from __future__ import annotations

import math


from ..studies.style import METHOD_NAMES
from .common import BenchSettings, LINMPC_IMPLS, PEERS, is_file_solver_row


def _fmt(value, digits=0):
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "—"
    return f"{value:.{digits}f}"


def _solver(row: dict) -> str:
    """The solver, and for linmpc's C step the instruction set its own loops ran in."""
    return f"{row['solver']} ({row['isa']})" if row.get("isa") else row["solver"]


def markdown(rows: list[dict], fits: dict, settings: BenchSettings, machine: str = "",
             horizon_fits: dict | None = None) -> str:
    lines = ["# linmpc benchmark", "", *([machine, ""] if machine else []),
             f"One core, medians and p99 over {settings.repeats} passes of recorded closed-loop data "
             f"(linmpc-c); peers and Python paths over the first {settings.peer_steps} steps of the "
             "first run, timed on their solve call only. Ratio: median over linmpc-c's median on the "
             "same steps. u0 error: p99 of max|u0 - u0_ref|, u0_ref solved by OSQP at 1e-10 (in the "
             "form the robot file's Python oracle solves), over the steps where it solved; for "
             "linmpc-c over the steps that applied their own solution, the steps that held the last "
             "input (time limit, failed solve) counted apart in 'held'. "
             "linmpc-python: the generated step called from Python; linmpc-python-casadi: CasADi's "
             "QP data Function from Python, then OSQP's Python interface. The peers get the QP data "
             "free; casadi-hpipm gets the condensed form of the same MPC (CasADi gives HPIPM one "
             "stage, a dense IPM). linmpc-c rows whose solver is not the robot file's choice time "
             "the same C step generated with that solver instead (ratio against the file's). "
             "p99 best pass: the p99 over the steps of each step's fastest pass, the step's own "
             "work without what interrupts one pass (linmpc-c rows). In brackets after a linmpc-c "
             "or linmpc-python row's solver: the instruction set its own loops ran in (the "
             "header's enum linmpc_isa; LINMPC_ISA=portable forces the portable build).", "",
             "| robot | method | impl | solver | median (us) | p99 (us) | p99 best pass (us) | ratio vs linmpc-c | u0 err p99 (rad) | held | iterations |",
             "|---|---|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        ratio = 1.0 if is_file_solver_row(r) else r.get("ratio")
        lines.append(f"| {r['robot']} | {METHOD_NAMES[r['method']]} | {r['impl']} | {_solver(r)} | {_fmt(r['median_us'])} | "
                     f"{_fmt(r['p99_us'])} | {_fmt(r.get('p99_best_pass_us'))} | {_fmt(ratio, 2)} | "
                     f"{r['u0_err_p99']:.1e} | "
                     f"{r.get('held_steps', '—')} | {_fmt(r['iters_median'])} |")
    lines += ["", "## Where linmpc-c's step goes (medians, us)", "",
              "| robot | method | solver | step | QP data | = linearization | + discretization | + QP build | solver update | solver solve | from Python: extra |",
              "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    overhead = {(r["robot"], r["method"]): r.get("python_overhead_us") for r in rows
                if r["impl"] == "linmpc-python"}
    for r in rows:
        if not is_file_solver_row(r):
            continue
        p = r["phases"]
        lines.append(f"| {r['robot']} | {METHOD_NAMES[r['method']]} | {_solver(r)} | {_fmt(r['median_us'], 1)} | "
                     f"{_fmt(p['qp_data']['median_us'], 1)} | {_fmt(p['linearization']['median_us'], 1)} | "
                     f"{_fmt(p['discretization']['median_us'], 1)} | {_fmt(r['qp_build_us'], 1)} | "
                     f"{_fmt(p['update']['median_us'], 1)} | {_fmt(p['solve']['median_us'], 1)} | "
                     f"{_fmt(overhead.get((r['robot'], r['method'])), 1)} |")
    if fits:
        lines += ["", "## Growth with joints (synthetic chain, linmpc-c median, t = a n^slope)", "",
                  "| method | slope | a (us) | joints | max log residual |", "|---|---:|---:|---|---:|"]
        for method, f in fits.items():
            lines.append(f"| {METHOD_NAMES[method]} | {f['slope']:.2f} | {f['a_us']:.2f} | "
                         f"{', '.join(map(str, f['joints']))} | {f['max_log_residual']:.2f} |")
    if horizon_fits:
        lines += ["", "## Growth with the horizon (linmpc-c median, t = a + slope N)", "",
                  "| robot | method | slope (us per step) | a (us) | horizons | medians (us) | max residual (us) |",
                  "|---|---|---:|---:|---|---|---:|"]
        for robot, by_method in horizon_fits.items():
            for method, f in by_method.items():
                lines.append(f"| {robot} | {METHOD_NAMES[method]} | {f['slope_us_per_step']:.2f} | "
                             f"{f['a_us']:.1f} | {', '.join(map(str, f['horizons']))} | "
                             f"{', '.join(_fmt(v) for v in f['median_us'])} | {f['max_residual_us']:.1f} |")
    return "\n".join(lines) + "\n"


def missing(result: dict) -> list[str]:
    """What the benchmark left out, one phrase each: the robots it skipped and, where the peers
    ran, every implementation without a row (a chosen peer that could not run)."""
    expected = (*LINMPC_IMPLS, *result["settings"].get("peers", PEERS))
    reasons = [f"{name} skipped ({why})" for name, why in result["skipped"].items()]
    present: dict[tuple[str, str], set] = {}
    for row in result["rows"]:
        present.setdefault((row["robot"], row["method"]), set()).add(row["impl"])
    absent: dict[tuple[str, str], list[str]] = {}
    for (robot, method), impls in present.items():
        if "linmpc-python-casadi" in impls:          # the peers were run for this robot
            for impl in expected:
                if impl not in impls:
                    absent.setdefault((robot, impl), []).append(method)
    reasons += [f"no {impl} rows for {robot} {', '.join(methods)}"
                for (robot, impl), methods in absent.items()]
    return reasons
