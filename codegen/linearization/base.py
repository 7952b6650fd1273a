"""The interface every linearization method implements.

A method turns the nonlinear model at the measured state x0 (and the input u0 applied last) into
the discrete linear model the MPC predicts with, as one or more blocks

    x_{k+1}[states] = Ad x_k[states] + Bd u_k[inputs] + c,

one block over the whole state for coupled methods (TS, FS), one per joint for CT. Every method
is built from the robot's CasADi Functions, so the Python path and the generated C share it.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..build import library_name
from ..compiled_kernel import compiled_kernel
from ..discretization import alpha_norm, squarings_for, zoh_affine, zoh_function

# States sampled to bound alpha_4([A B] dt) when the number of squarings is fixed at build time.
NORM_SAMPLES = 64


@dataclass(frozen=True)
class LinearBlock:
    """One discrete affine model over a subset of the state and input."""

    A: ca.SX
    B: ca.SX
    c: ca.SX
    states: np.ndarray   # indices into the robot's state vector
    inputs: np.ndarray   # indices into the robot's input vector


class ParametrizedModel:
    """The symbolic model's Functions with the run-time parameters p bound: what methods build on."""

    def __init__(self, symbolic, p):
        self.symbolic, self.p = symbolic, p

    def dynamics(self, x, u):
        return self.symbolic.parametric["dynamics"](x, u, self.p)

    def dynamics_jacobians(self, x, u):
        return self.symbolic.parametric["dynamics_jacobians"](x, u, self.p)

    def state_space(self, x):
        return self.symbolic.parametric["state_space"](x, self.p)


class Linearization(ABC):
    """A method of linearizing and discretizing a robot's dynamics for MPC."""

    name: str = ""
    coupled: bool = True     # False: n independent per-joint blocks
    description: str = ""
    # What the rest of linmpc reads of a method (nothing downstream switches on its name):
    label: str = ""                       # in tables and legends ("TS"); its controller "TS-MPC"
    default_formulation: str = "condensed"
    timing_name: str = "state_space"      # the benchmark's name for its continuous model's Function
    hold_name: str = "zoh"                # ... and for its hold's (timed_hold), <timing_name>_<hold_name>
    opt_in: bool = False                  # generated only for robots whose file has [mpc.<name>]
    prediction_model_of: str | None = None  # predicts with this method's model (a cost variant)

    def __init__(self, robot, squarings: int | None = None):
        self.robot = robot
        self.squarings = self.default_squarings(robot) if squarings is None else int(squarings)
        sym = robot.symbolic
        self.parameters = sym.parameters
        self.x0 = ca.SX.sym("x0", robot.n_states)
        self.u0 = ca.SX.sym("u0", robot.n_inputs)
        self.p = ca.SX.sym("p", self.parameters.size)
        self.blocks = self.build_blocks(ParametrizedModel(sym, self.p), self.x0, self.u0)
        outputs, names = [], []
        for b, block in enumerate(self.blocks):
            # constant zeros become structural, so the QPs built on these blocks are sparse
            outputs += [ca.sparsify(block.A), ca.sparsify(block.B), ca.sparsify(block.c)]
            names += [f"A{b}", f"B{b}", f"c{b}"]
        self.function = ca.Function(f"{self.name}_model", [self.x0, self.u0, self.p], outputs,
                                    ["x0", "u0", "p"], names)

    @abstractmethod
    def build_blocks(self, model: ParametrizedModel, x0, u0) -> list[LinearBlock]:
        """The discrete blocks as CasADi expressions of the symbols x0, u0 and model.p."""

    def tracked_output(self, x, goal, p):
        """What the MPC's tracking weight acts on. None: the joint angles against the goal, one
        weight per joint. Else (C, y), expressions of the measured state x, the goal and the
        model parameters p: the stage cost tracks ||C x_k - y||^2, weighted by the first entry of
        weight_tracking, in place of the joint angles."""
        return None

    def continuous_affine(self, x, u):
        """(A, B, w) of the continuous affine model the method discretizes, at the robot's own
        parameters (the benchmark times this apart from the hold)."""
        return self.robot.symbolic.state_space(x)

    def discretize(self, a, b, w):
        hold = compiled_kernel(library_name(self.robot.name),
                               zoh_function(a.shape[0], b.shape[1] + 1, self.robot.dt, self.squarings))
        return zoh_affine(a, b, w, hold)

    @classmethod
    def hold_function_name(cls) -> str:
        """The name of the benchmark's Function of this method's hold: ``<timing_name>_<hold_name>``."""
        return f"{cls.timing_name}_{cls.hold_name}"

    def timed_hold(self, a, b, w):
        """The method's hold of a continuous model (A, B, w), three outputs: what the benchmark
        times apart from the linearization (``timing_name``). Default: the whole arm's."""
        return self.discretize(a, b, w)

    def evaluate(self, x0, u0, p=None) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Numeric (Ad, Bd, c) per block at a state and input (and model parameters: default
        the robot's)."""
        p = self.parameters.defaults if p is None else np.asarray(p, float)
        out = self.function(np.asarray(x0, float), np.asarray(u0, float), p)
        out = out if isinstance(out, (list, tuple)) else [out]
        values = [np.array(v, dtype=float) for v in out]
        return [(values[3 * b], values[3 * b + 1], values[3 * b + 2].ravel())
                for b in range(len(self.blocks))]

    @staticmethod
    def default_squarings(robot) -> int:
        """Squarings for the largest ``alpha_norm`` of the augmented [[A B w], 0] dt seen over
        sampled states, plus two for margin.

        The fixed-state A(x) bounds TS's Jacobian at the same states up to the Coriolis
        derivative; one squaring covers that and states outside the sample, one the corners of
        the run-time parameter ranges (tests compare the hold with scipy's expm there).
        """
        rng = np.random.default_rng(0)
        x_eq, u_eq = robot.equilibrium()
        n = robot.n_joints
        worst = 0.0
        for k in range(NORM_SAMPLES):
            x = x_eq.copy()
            if k:
                x[:n] = rng.uniform(-2, 2, n)
                x[n:2 * n] = rng.uniform(np.maximum(robot.q_lower, -3), np.minimum(robot.q_upper, 3))
            a, b, w = (np.array(v, dtype=float) for v in robot.symbolic.state_space(x))
            top = np.hstack([a, b, w.reshape(-1, 1)]) * robot.dt
            augmented = np.vstack([top, np.zeros((top.shape[1] - top.shape[0], top.shape[1]))])
            worst = max(worst, alpha_norm(augmented))
        return squarings_for(worst) + 2
