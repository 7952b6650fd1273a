"""Antagonistic pneumatic chambers (paper Eq. 10-17), as on Nightcrawler.

Interpretation of Eq. 10 (as extracted it adds M^-1 G, an acceleration, to a torque): the
physically consistent model is

    M(q) qdd + C(q, qd) qd + G(q) = Gamma+ p+ - Gamma- p- - Ks q - Kd qd        (torque balance)
    dp+/dt = -alpha+ p+ + beta+ p+des,   dp-/dt = -alpha- p- + beta- p-des      (Eq. 12)

so qdd = M^-1 [Gamma+ p+ - Gamma- p- - Ks q - (C + Kd) qd] - M^-1 G, which is Eq. 13 with
the gravity term entering as -M^-1 G (Eq. 13's additive M^-1 G with G's sign taken as the
torque gravity exerts). State z = [p+, p-], input u = [p+des, p-des], all per joint.
"""
from __future__ import annotations

import numpy as np

from .base import ActuationModel, ParameterSpec, is_casadi, like


class PneumaticActuation(ActuationModel):
    name = "pneumatic"
    input_limits = ("p_min", "p_max")
    gravity_compensated = False
    extra_states_per_joint = 2
    inputs_per_joint = 2
    input_names = ("p_plus_des", "p_minus_des")
    input_units = ("kPa", "kPa")
    extra_state_names = ("p_plus", "p_minus")
    extra_state_units = ("kPa", "kPa")
    law = ("antagonistic chambers, M(q) qdd + C(q, qd) qd + G(q) = gamma_plus p_plus - gamma_minus "
           "p_minus - Ks q - Kd qd, each chamber dp/dt = -alpha p + beta p_des (paper Eq. 10-17)")
    gains = ("gamma_plus", "gamma_minus")
    chambers = True
    parameters = {
        "ks": ParameterSpec("N*m/rad", allow_zero=True, description="joint stiffness Ks"),
        "kd": ParameterSpec("N*m*s/rad", allow_zero=True, description="joint viscous damping Kd"),
        "gamma_plus": ParameterSpec("N*m/kPa", description="torque per pressure, + chamber"),
        "gamma_minus": ParameterSpec("N*m/kPa", description="torque per pressure, - chamber"),
        "alpha_plus": ParameterSpec("1/s", description="pressure pole, + chamber"),
        "alpha_minus": ParameterSpec("1/s", description="pressure pole, - chamber"),
        "beta_plus": ParameterSpec("1/s", description="pressure input gain, + chamber"),
        "beta_minus": ParameterSpec("1/s", description="pressure input gain, - chamber"),
        "p_min": ParameterSpec("kPa", allow_zero=True, description="lowest chamber pressure",
                               enters_dynamics=False),
        "p_max": ParameterSpec("kPa", description="highest chamber pressure", enters_dynamics=False),
    }

    def _split(self, v):
        n = self.values["ks"].shape[0]   # numpy or CasADi: both have shape
        return v[:n], v[n:2 * n]

    def joint_torque(self, q, qd, z, u):
        p_plus, p_minus = self._split(z)
        return (self.p("gamma_plus", q) * p_plus - self.p("gamma_minus", q) * p_minus
                - self.p("ks", q) * q - self.p("kd", q) * qd)

    def chamber_torque_sum(self, z):
        """gamma+ p+ + gamma- p- (N*m per joint): what a moment arm that changes with the joint's
        angle turns into stiffness (the plant's chamber-stiffness option; the model's gamma are
        constant)."""
        p_plus, p_minus = self._split(z)
        return self.values["gamma_plus"] * p_plus + self.values["gamma_minus"] * p_minus

    def actuator_rate(self, z, u):
        # z = [p+, p-] and u = [p+des, p-des] stack the chambers alike: one product a term
        return -self._chambers("alpha", z) * z + self._chambers("beta", z) * u

    def __init__(self, values):
        super().__init__(values)
        # the poles and gains of the + and - chambers stacked as z stacks them, once: the values
        # never change, and the plant asks for them a few hundred thousand times a study
        self._stacked = {}
        for key in ("alpha", "beta"):
            plus, minus = self.values[f"{key}_plus"], self.values[f"{key}_minus"]
            if is_casadi(plus) or is_casadi(minus):
                import casadi as ca
                self._stacked[key] = ca.vertcat(plus, minus)
            else:
                self._stacked[key] = np.concatenate([plus, minus])

    def _chambers(self, key: str, reference):
        return like(self._stacked[key], reference)

    def equilibrium(self, q, gravity):
        """Rest at q with the chamber pair centred in its range, so both sides keep authority."""
        v = self.values
        torque = v["ks"] * q + gravity          # what the chambers must supply
        centre = 0.5 * (v["p_min"] + v["p_max"])
        # gamma+ p+ - gamma- p- = torque, with (p+ + p-)/2 = centre where the bounds allow it
        p_plus = (torque + v["gamma_minus"] * 2 * centre) / (v["gamma_plus"] + v["gamma_minus"])
        p_minus = 2 * centre - p_plus
        z = np.concatenate([p_plus, p_minus])
        u = np.concatenate([v["alpha_plus"] / v["beta_plus"] * p_plus,
                            v["alpha_minus"] / v["beta_minus"] * p_minus])
        return z, u
