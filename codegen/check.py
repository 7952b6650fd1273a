"""Generation's first check: a QpProblem fits the robot and the C the generator emits for it."""
from __future__ import annotations

import numpy as np

from .methods import METHOD_PATTERN
from .qp_problem import QpProblem


class GenerationError(ValueError):
    """A problem or function that cannot be generated; the message names what is wrong."""


def check_problem(robot, problem: QpProblem) -> None:
    where = f"QpProblem {problem.method!r} of {problem.robot!r}"

    def fail(message):
        raise GenerationError(f"{where}: {message}")

    if problem.robot != robot.name:
        fail(f"is for robot {problem.robot!r}, not {robot.name!r}")
    if not METHOD_PATTERN.match(problem.method):
        fail(f"method must match {METHOD_PATTERN.pattern} (it names C functions)")
    f = problem.qp_data
    if (f.n_in(), f.n_out()) != (4, 5):
        fail(f"qp_data must map (x, goal, u_prev, p) to (P, q, A, l, u); it has {f.n_in()} inputs "
             f"and {f.n_out()} outputs")
    expected_in = (robot.n_states, robot.n_joints, robot.n_inputs, problem.parameters.size)
    for i, (name, size) in enumerate(zip(("x", "goal", "u_prev", "p"), expected_in)):
        if f.sparsity_in(i).shape != (size, 1):
            fail(f"qp_data input {name} must be a ({size}, 1) vector, not {f.sparsity_in(i).shape}")
    P_sp, A_sp, blocks = problem.P_sparsity, problem.A_sparsity, problem.n_blocks
    if not isinstance(blocks, int) or blocks < 1:
        fail(f"n_blocks must be a positive integer, not {blocks!r}")
    if not (P_sp.is_square() and P_sp.is_triu()):
        fail("P_sparsity must be square and upper triangular")
    if A_sp.size2() != P_sp.size1():
        fail(f"A_sparsity has {A_sp.size2()} columns for {P_sp.size1()} variables")
    sizes = (P_sp.nnz(), problem.n_variables, A_sp.nnz(), problem.n_constraints,
             problem.n_constraints)
    for i, (name, size) in enumerate(zip(("P", "q", "A", "l", "u"), sizes)):
        sparsity = f.sparsity_out(i)
        if not sparsity.is_dense() or sparsity.shape != (blocks * size, 1):
            fail(f"qp_data output {name} must be a dense ({blocks * size}, 1) vector "
                 f"({blocks} blocks of {size}), not {sparsity.shape} with {sparsity.nnz()} nonzeros")
    input_map = np.asarray(problem.input_map)
    if (input_map.ndim != 2 or input_map.shape[0] != blocks
            or not 1 <= input_map.shape[1] <= problem.n_variables):
        fail(f"input_map must have shape ({blocks}, inputs per block), not {input_map.shape}")
    if sorted(input_map.ravel().tolist()) != list(range(robot.n_inputs)):
        fail(f"input_map must place every one of the {robot.n_inputs} inputs exactly once: "
             f"{input_map.tolist()}")
    if not problem.matrices_change:
        for i, name in ((0, "P"), (2, "A")):
            for j in range(3):
                if f.jac_sparsity(i, j).nnz():
                    fail(f"matrices_change is False but {name} depends on qp_data input "
                         f"{f.name_in(j)}")
    if not isinstance(problem.horizon, int) or problem.horizon < 1:
        fail(f"horizon must be a positive integer, not {problem.horizon!r}")


def qp_data_at(problem: QpProblem, point) -> list[np.ndarray]:
    values = problem.data(*point)
    for name, v in zip(("P", "q", "A", "l", "u"), values):
        if not np.all(np.isfinite(v)):
            raise GenerationError(f"QpProblem {problem.method!r}: qp_data output {name} is not finite "
                                  "at the robot's equilibrium (infinite bounds must be +-OSQP_INFTY)")
    return values
