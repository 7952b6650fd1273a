"""`make demo`'s report (runtime/demo.py) on a small run: every section, Markdown tables, the
figures it links, units in the JSON keys, and the robustness study's pinned verdicts."""
import json
import re

import numpy as np
import pytest

from linmpc.runtime.demo import run_demo
from linmpc.runtime.studies.robustness import robustness_table

pytestmark = pytest.mark.builds_c

# The small demo: baxter's accuracy only, the payload, mismatch and tuning studies on baxter, the
# first step test of each robot for 0.6 s, the robustness sweep at three scales and Kd x3; every
# other study takes the robots whose file names it.
SMALL = dict(robots={"accuracy": ("baxter",), "payload": ("baxter",), "tune-study": ("baxter",),
                     "mismatch": ("baxter",)},
             tests=1, duration=0.6, inertia_scales=(0.25, 1.0, 2.0), tune_trials=3,
             tune_sensitivity_samples=2, tune_jobs=1, nmpc_duration=0.1, poses_duration=0.3)
SECTIONS = ["## Model accuracy (Sec. V, Fig. 3)", "## Step tests: baxter (Sec. VI, Table I, Fig. 4)",
            "## Step tests: baxter7 (Sec. VIII-A)", "## Step tests: nightcrawler (Sec. VIII-B, Fig. 8)",
            "## Nonlinear MPC baseline: baxter", "## Robustness: baxter (Sec. VII, Fig. 5)",
            "## What the model leaves out (the paper's hardware results)",
            "## Pose to pose: baxter7 (Sec. VIII-A, Figs. 6-7)",
            "## Payload pick-up (future work)", "## Tuning study (is CT easier to tune?)",
            "## Compute time per control step"]
# Keys that once named a quantity without its unit (or the joints two ways)
UNITLESS_KEYS = {"dt", "duration", "horizon", "horizons", "joints", "input", "t", "q", "qd"}


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("results")
    lines = []
    report = run_demo(out, progress=lines.append, **SMALL)
    assert report == out / "report.md"
    return out, report.read_text(), lines


def test_report_has_every_section_and_markdown_tables_only(demo):
    _, text, progress = demo
    headings = [line for line in text.splitlines() if line.startswith("## ")]
    assert headings == SECTIONS
    assert any(line.startswith("[demo") for line in progress)
    lines = text.splitlines()
    # every table: a header, a separator row, rows with as many cells; a fixed-width table
    # pasted without a fence would be lines of aligned text outside any of them
    tables = 0
    for i, line in enumerate(lines):
        if line.startswith("|") and (i == 0 or not lines[i - 1].startswith("|")):
            tables += 1
            assert re.fullmatch(r"\|(---:?\|)+", lines[i + 1]), lines[i + 1]
            end = next((k for k, row in enumerate(lines[i:]) if not row.startswith("|")), len(lines) - i)
            assert all(row.count("|") == line.count("|") for row in lines[i:i + end]), line
    # accuracy (2) and its error bounds, Table I and the paper comparison, effort-bounded,
    # robustness, Nightcrawler, baxter7, the MuJoCo plant (baxter, baxter7), the mismatch sweep,
    # the tuning study and its Table I fit, compute time; the nonlinear MPC's metrics and timing,
    # the poses' errors
    assert tables == 21
    assert not any(re.match(r"(method|TS|FS|CT) +\S", line) for line in lines)
    # the paper comparison names its columns, not the JSON keys
    assert "| TS-MPC | 90% rise (s) | 0.11, 0.08, 0.07 |" in text
    assert not re.search(r"\b(rise_s|settle_s|overshoot_pct)\b", text)


def test_report_links_every_figure_it_wrote(demo):
    out, text, _ = demo
    linked = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    written = sorted(p.name for p in [*out.glob("*.png"), *out.glob("*.gif")])
    assert sorted(linked) == written
    assert {"accuracy_baxter.png", "accuracy_baxter_horizons.png", "accuracy_baxter_bounds.png",
            "steps_baxter.png", "steps_baxter_effort_bounded.png", "robustness_baxter.png",
            "robustness_baxter_metrics.png", "mismatch_baxter.png", "steps_nightcrawler.png",
            "steps_nightcrawler_plan.png",
            "steps_baxter7.png", "payload_baxter.png", "tune_study.png", "steps_baxter_nmpc.png",
            "poses_baxter7.png", "steps_baxter_ct.gif", "steps_baxter7_ct.gif",
            "steps_nightcrawler_ct.gif", "poses_baxter7_ct.gif", "payload_baxter_ct.gif"} == set(written)
    for name in written:
        header = (out / name).read_bytes()[:8]
        assert header == b"\x89PNG\r\n\x1a\n" or header[:6] == b"GIF89a", name
        assert (out / name).stat().st_size > 20_000, name
    # each video's frames are a run: the arm moves from the first to the last
    from PIL import Image
    for name in (n for n in written if n.endswith(".gif")):
        with Image.open(out / name) as video:
            assert video.n_frames > 5, name


def test_every_json_key_carries_its_unit(demo):
    out, _, _ = demo

    def keys(value):
        if isinstance(value, dict):
            for key, item in value.items():
                yield key
                yield from keys(item)
        elif isinstance(value, list):
            for item in value:
                yield from keys(item)

    files = sorted(out.glob("*.json"))
    # with the tuning study's, the nonlinear MPC baseline's, the poses', MuJoCo's, the mismatch sweep's
    assert len(files) == 17
    for path in files:
        found = set(keys(json.loads(path.read_text())))
        assert not found & UNITLESS_KEYS, (path.name, found & UNITLESS_KEYS)
        assert "joint_names" in found and "dt_s" in found, path.name


# The robustness study of the small demo (first step test, 0.6 s), measured on this commit's
# code: per controller model and method, stable, and the mean over links of rise (s), settling
# time (s), overshoot (%) and the largest error over the last 0.2 s (deg). 5 % bands, with floors
# for values near zero: a change of the models, the controllers or the metrics that moves a
# verdict of the report moves these.
PINNED_ROBUSTNESS = {
    "inertia_x0.25": {"ts": (True, 0.1003, 0.1941, 9.556, 0.273), "fs": (True, 0.0996, 0.1927, 9.426, 0.275),
                      "ct": (True, 0.0814, 0.1795, 12.707, 0.050)},
    "inertia_x1": {"ts": (True, 0.1183, 0.1501, 0.0, 0.008), "fs": (True, 0.1188, 0.1508, 0.0, 0.008),
                   "ct": (True, 0.0930, 0.2161, 3.772, 0.431)},
    "inertia_x2": {"ts": (True, 0.1525, 0.1945, 0.007, 0.117), "fs": (True, 0.1525, 0.1949, 0.004, 0.114),
                   "ct": (True, 0.1248, 0.2969, 5.732, 0.802)},
    "kd_x3": {"ts": (True, 0.1148, 0.1455, 0.0, 0.007), "fs": (True, 0.1155, 0.1466, 0.0, 0.006),
              "ct": (True, 0.0921, 0.1861, 3.908, 0.436)},
}


def test_robustness_reproduces_the_pinned_verdicts_and_metrics(demo):
    out, text, _ = demo
    result = json.loads((out / "robustness_baxter.json").read_text())
    assert list(result["variants"]) == list(PINNED_ROBUSTNESS)
    for key, methods in PINNED_ROBUSTNESS.items():
        for method, (stable, rise, settle, overshoot, end_error) in methods.items():
            s = result["variants"][key]["methods"][method]
            assert s["stable"] is stable, (key, method)
            measured = np.array([np.mean(s["rise_s"]), np.mean(s["settle_s"]),
                                 np.mean(s["overshoot_pct"]), s["end_error_deg"]])
            pinned = np.array([rise, settle, overshoot, end_error])
            band = 0.05 * np.abs(pinned) + np.array([1e-3, 1e-3, 0.5, 0.01])
            assert np.all(np.abs(measured - pinned) <= band), (key, method, measured, pinned)
    # one compact table in the report (not Table I per variant), its rows the variants
    table = robustness_table(result)
    assert table in text
    assert [row.split(" | ")[0] for row in table.splitlines() if row.startswith("| mass") or
            row.startswith("| Kd")] == ["| mass & inertia x0.25", "| mass & inertia x1",
                                         "| mass & inertia x2", "| Kd x3"]
    assert "| mass & inertia x1 | 0.118 / 0.150 / 0.0 | " in table
    assert "TS-MPC with the mass/inertia sweep: stable at every scale." in text


def test_the_mujoco_plant_runs_the_same_step_tests(demo):
    """Each robot whose file lists mujoco-plant: the runs on both plants agree to 1e-4 deg."""
    _, text, _ = demo
    sections = text.split("### On the MuJoCo plant")[1:]
    assert len(sections) == 2                   # baxter's and baxter7's
    for section in sections:
        table = section.split("\n\n")[2]         # after the heading and the paragraph
        rows = [line.split("|") for line in table.splitlines()[2:]]
        assert [row[1].strip() for row in rows] == ["TS-MPC", "FS-MPC", "CT-MPC"]
        assert all(float(row[4]) < 1e-4 for row in rows), rows
