"""A synthetic serial arm of any number of joints, for the benchmark's scaling with joints.

``write_chain(parent, n)`` writes the robot folder ``parent/chain<n>/`` (a URDF and robot.toml, as
any robot: adding a robot is adding a folder). The arm: n revolute joints about alternating z and y
axes, light links 0.15 m long along x, lighter towards the tip, under Baxter-like impedance gains
(kp from 30 down to 4 N*m/rad, kd from 1 down to 0.1 N*m*s/rad) and the 7-DoF Baxter's MPC settings; it
also generates CT-J, CT decoupled before the hold, with CT's weights.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

LINK_LENGTH_M = 0.15
LINK_RADIUS_M = 0.03
MASS_KG = (2.0, 0.3)            # first and last link, geometric in between
KP = (30.0, 4.0)                # N*m/rad, first and last joint (the 7-DoF Baxter: 30 ... 4)
KD = (1.0, 0.1)                 # N*m*s/rad (the 7-DoF Baxter: 1 ... 0.1)
EFFORT_NM = 40.0
LIMIT_RAD = 2.5
DT_S = 0.005                    # 200 Hz, as the 7-DoF Baxter

# The 7-DoF Baxter's [mpc] weights (TS/FS and CT's own), so every chain runs the same controller
# configuration; the Riccati solver for every method, the fastest at 10-20 joints (`linmpc bench`
# times it against DAQP). The CT methods' Python oracle (OSQP's
# Python interface, its default settings) solves the condensed form, as the 7-DoF Baxter's does.
MPC_TOML = """
[mpc]
horizon = 20
formulation = "sparse"
solver = "riccati"
{extra}
[mpc.weights]
tracking = 1000.0
velocity = 1.5
input_rate = 1.0
""" + "".join(f"""[mpc.{method}]
python_formulation = "condensed"
[mpc.{method}.weights]
tracking = 300.0
velocity = 3.0
input_rate = 30.0
""" for method in ("ct", "ctj"))     # CT-J (coupling_torque_joint.py) with CT's settings


def _spread(ends: tuple[float, float], n: int, geometric: bool = False) -> np.ndarray:
    if n == 1:
        return np.array([ends[0]])
    return np.geomspace(*ends, n) if geometric else np.linspace(*ends, n)


def chain_urdf(n: int) -> str:
    masses = _spread(MASS_KG, n, geometric=True)
    lines = ['<?xml version="1.0"?>', f'<robot name="chain{n}">', '  <link name="base"/>']
    parent = "base"
    for i, m in enumerate(masses):
        axis = "0 0 1" if i % 2 == 0 else "0 1 0"
        origin = "0 0 0" if i == 0 else f"{LINK_LENGTH_M} 0 0"
        along = m * LINK_LENGTH_M ** 2 / 12 + m * LINK_RADIUS_M ** 2 / 4
        lines += [
            f'  <joint name="j{i + 1}" type="revolute">',
            f'    <parent link="{parent}"/><child link="l{i + 1}"/>',
            f'    <origin xyz="{origin}" rpy="0 0 0"/><axis xyz="{axis}"/>',
            f'    <limit lower="{-LIMIT_RAD}" upper="{LIMIT_RAD}" effort="{EFFORT_NM}" velocity="3.0"/>',
            '  </joint>',
            f'  <link name="l{i + 1}"><inertial>',
            f'    <origin xyz="{LINK_LENGTH_M / 2} 0 0" rpy="0 0 0"/><mass value="{m:.6g}"/>',
            f'    <inertia ixx="{m * LINK_RADIUS_M ** 2 / 2:.6g}" ixy="0" ixz="0" iyy="{along:.6g}" '
            f'iyz="0" izz="{along:.6g}"/>',
            '  </inertial></link>',
        ]
        parent = f"l{i + 1}"
    return "\n".join(lines + ["</robot>", ""])


def chain_toml(n: int, mpc_extra: str = "") -> str:
    def values(v):
        return "[" + ", ".join(f"{x:.6g}" for x in v) + "]"

    start = 0.3 * np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    return f"""# Synthetic {n}-joint serial arm for the benchmark (runtime/synthetic_chain.py); not a real robot.
name = "chain{n}"
description = "synthetic serial chain, {n} joints about alternating z/y axes, impedance-controlled, 200 Hz"
model = "impedance"

[urdf]
path = "chain{n}.urdf"

[joints]
free = [{", ".join(f'"j{i + 1}"' for i in range(n))}]

[parameters]
dt = {{ value = {DT_S}, unit = "s", source = "chosen: 200 Hz, as the 7-DoF Baxter" }}
kp = {{ value = {values(_spread(KP, n))}, unit = "N*m/rad", source = "chosen: the 7-DoF Baxter's range" }}
kd = {{ value = {values(_spread(KD, n))}, unit = "N*m*s/rad", source = "chosen: the 7-DoF Baxter's range" }}

[start]
q = {{ value = {values(start)}, unit = "rad", source = "chosen: alternating 0.3 rad" }}
""" + MPC_TOML.format(extra=mpc_extra)


def write_chain(parent: Path, n: int, mpc_extra: str = "") -> Path:
    """The folder of the n-joint chain under ``parent``; ``mpc_extra``: more TOML lines in [mpc]."""
    if n < 1:
        raise ValueError(f"a chain needs at least one joint, got {n}")
    folder = Path(parent) / f"chain{n}"
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"chain{n}.urdf").write_text(chain_urdf(n))
    (folder / "robot.toml").write_text(chain_toml(n, mpc_extra))
    return folder
