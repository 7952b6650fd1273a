"""Joint impedance control (paper Eq. 3-4), as on Baxter's series-elastic joints.

tau = Kp (qdes - q) - Kd qd, with gravity compensated by the low-level controller (Eq. 2):
M(q) qdd + C(q, qd) qd = tau. The input is u = qdes.
"""
from __future__ import annotations

import numpy as np

from .base import ActuationModel, ParameterSpec


class ImpedanceActuation(ActuationModel):
    name = "impedance"
    gravity_compensated = True
    inputs_per_joint = 1
    input_names = ("qdes",)
    input_units = ("rad",)
    law = ("joint impedance, tau = Kp (qdes - q) - Kd qd, gravity compensated by the robot's own "
           "controller: M(q) qdd + C(q, qd) qd = tau (paper Eq. 2-4)")
    gains = ("kp", "kd")
    parameters = {
        "kp": ParameterSpec("N*m/rad", description="joint impedance stiffness Kp"),
        "kd": ParameterSpec("N*m*s/rad", allow_zero=True, description="joint impedance damping Kd"),
    }

    def joint_torque(self, q, qd, z, u):
        return self.p("kp", q) * (u - q) - self.p("kd", q) * qd

    def equilibrium(self, q, gravity):
        return np.zeros(0), np.array(q, dtype=float)
