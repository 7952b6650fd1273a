"""TS, the Taylor-series method (paper Sec. IV-A, Eq. 19-20).

First-order expansion of f about the current state and input, the affine term kept:
xdot ~ f(x0, u0) + Jx (x - x0) + Ju (u - u0) = Jx x + Ju u + (f0 - Jx x0 - Ju u0).
Jacobians are exact, the symbolic model's (CasADi's AD through RNEA and the mass matrix's
solve: codegen/symbolic.py), or, as the paper did, by finite differences (``jacobian="forward"``
or ``"central"``) of the dynamics Function, so numeric and symbolic Jacobians can be compared.
The affine term is discretized with the same zero-order hold as the input (Eq. 20 is its
first-order approximation dt * f0).
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from .base import LinearBlock, Linearization

JACOBIANS = ("exact", "forward", "central")
# Relative steps that balance truncation against rounding: sqrt(eps) and cbrt(eps).
FD_STEP = {"forward": np.finfo(float).eps ** 0.5, "central": np.finfo(float).eps ** (1 / 3)}


def finite_difference_jacobian(f: ca.Function, x, u, wrt: int, scheme: str):
    """Jacobian of f(x, u) in argument ``wrt`` (0: x, 1: u) by finite differences, symbolically."""
    args = [x, u]
    base = args[wrt]
    f0 = f(x, u)
    columns = []
    for k in range(base.numel()):
        h = FD_STEP[scheme] * ca.fmax(1.0, ca.fabs(base[k]))
        step = ca.DM.zeros(base.numel())
        step[k] = 1
        plus = list(args)
        plus[wrt] = base + step * h
        if scheme == "forward":
            columns.append((f(*plus) - f0) / h)
        else:
            minus = list(args)
            minus[wrt] = base - step * h
            columns.append((f(*plus) - f(*minus)) / (2 * h))
    return ca.horzcat(*columns)


class TaylorSeries(Linearization):
    name = "ts"
    coupled = True
    description = "Taylor series about the current state and input, affine term kept"
    label = "TS"
    timing_name = "jacobians"

    def __init__(self, robot, squarings: int | None = None, jacobian: str = "exact"):
        if jacobian not in JACOBIANS:
            raise ValueError(f"jacobian must be one of {', '.join(JACOBIANS)}, got '{jacobian}'")
        self.jacobian = jacobian
        super().__init__(robot, squarings)

    def jacobians(self, model, x0, u0):
        """(f0, df/dx, df/du) at (x0, u0)."""
        if self.jacobian == "exact":
            return model.dynamics_jacobians(x0, u0)
        f0 = model.dynamics(x0, u0)
        return (f0, finite_difference_jacobian(model.dynamics, x0, u0, 0, self.jacobian),
                finite_difference_jacobian(model.dynamics, x0, u0, 1, self.jacobian))

    def continuous_affine(self, x, u):
        f0, jx, ju = self.continuous(x, u)
        return jx, ju, f0 - jx @ x - ju @ u

    def build_blocks(self, model, x0, u0):
        f0, jx, ju = self.jacobians(model, x0, u0)
        parametric = ca.Function("jacobians", [x0, u0, model.p], [f0, jx, ju])
        at_defaults = parametric(x0, u0, ca.DM(self.robot.symbolic.parameters.defaults))
        # at the robot's own parameters: what the Jacobian study times and compares
        self.continuous = ca.Function(f"ts_{self.jacobian}_jacobians", [x0, u0], list(at_defaults),
                                      ["x0", "u0"], ["f", "df_dx", "df_du"])
        ad, bd, cd = self.discretize(jx, ju, f0 - jx @ x0 - ju @ u0)
        r = self.robot
        return [LinearBlock(ad, bd, cd, np.arange(r.n_states), np.arange(r.n_inputs))]
