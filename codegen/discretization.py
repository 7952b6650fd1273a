"""Zero-order-hold discretization (paper Eq. 18) by a matrix exponential CasADi can emit.

``casadi.expm`` needs a plugin the wheel does not ship and has no SX support, so the exponential
of the augmented matrix M = [[A, B, w], [0, 0, 0]] dt is computed here by its Taylor series of
degree 18 with scaling and squaring. The series needs matrix products only (a Pade approximant
also needs a linear solve, which CasADi emits as a sparse QR: half of a 40-state hold's time).
Everything stays in the top block rows: powers of M are [A^k, A^(k-1) [B w]] dt^k, and squaring
[[Phi, Gam], [0, I]] gives [[Phi^2, Phi Gam + Gam], [0, I]], so the zero rows of M are never
multiplied. The result is

    x_{k+1} = Ad x_k + Bd u_k + cd,   [Ad, Bd, cd] = top rows of expm(M),

which treats the affine term w as an input held over the step, the discretization consistent
with the ZOH of u (used for TS's Taylor remainder and Nightcrawler's gravity term).
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np

# T_18(X) = sum_j X^(4j) P_j(X), P_j of degree <= 3 (Paterson-Stockmeyer): 3 products for X^2 .. X^4
# and 4 for the Horner steps in X^4, 7 in all, and one that sums the P_j's terms.
TAYLOR_DEGREE = 18
TAYLOR_BLOCK = 4
TAYLOR_COEFFICIENTS = [1.0 / math.factorial(k) for k in range(TAYLOR_DEGREE + 1)]
# alpha(M / 2^s) at or below this keeps the series' remainder under the unit roundoff: by Al-Mohy
# and Higham (2009, Thm 4.2 with p = 4, p (p - 1) <= 19) it is at most sum_{k>18} alpha^k / k!,
# 8e-18 at alpha = 1.
SCALED_NORM_LIMIT = 1.0


def alpha_norm(m: np.ndarray) -> float:
    """alpha_4(M) = max(||M^4||^(1/4), ||M^5||^(1/5)) (1-norms), by which Al-Mohy and Higham (2009,
    Thm 4.2) bound the remainder of a power series starting at degree 12 or later instead of by
    ||M||. It is far smaller for a manipulator's A dt (0.7 against 13 on 7-DoF Baxter), whose
    large entries do not compound: fewer squarings, each a dense product less in the hold."""
    m = np.asarray(m, dtype=float)
    p4 = np.linalg.matrix_power(m, 4)
    return max(np.linalg.norm(p4, 1) ** 0.25, np.linalg.norm(p4 @ m, 1) ** 0.2)


def squarings_for(norm_bound: float) -> int:
    """Number of squarings that scales a matrix whose ``alpha_norm`` is ``norm_bound`` below the
    limit."""
    if not (np.isfinite(norm_bound) and norm_bound >= 0):
        raise ValueError(f"norm bound must be finite and non-negative, got {norm_bound}")
    if norm_bound <= SCALED_NORM_LIMIT:
        return 0
    return int(math.ceil(math.log2(norm_bound / SCALED_NORM_LIMIT)))


def zoh(a, b, dt: float, squarings: int):
    """(Ad, Bd) with exp([[A, B], [0, 0]] dt) = [[Ad, Bd], [0, I]], for any CasADi type.

    ``b`` may hold extra columns (an affine term w as its last column gives cd).
    ``squarings`` is fixed when the expression is built; choose it with ``squarings_for``
    from a bound on alpha([A B] dt) over the states the controller will see.
    """
    n, width = a.shape[0], a.shape[0] + b.shape[1]
    top = ca.horzcat(a, b) * (dt / 2.0 ** squarings)          # top rows of X = M / 2^s
    powers = [top]                                             # of X^1 .. X^4
    while len(powers) < TAYLOR_BLOCK:
        powers.append(top[:, :n] @ powers[-1])
    # Every term of the Horner steps below that is not a product, as one product of the terms'
    # top rows (as columns) with their coefficients: one pass over the terms, where a scaled sum
    # takes two per term (scale, add). X^0's top rows are [I 0]; X^4 H for H = [[Hp, Hq],
    # [0, c I]] has top rows [P4 Hp, P4 Hq + c Q4], X^4 = [P4 Q4].
    identity = ca.DM(np.eye(n, width).reshape(-1, 1, order="F"))
    fourth = ca.vec(powers[-1])
    terms = ca.horzcat(identity, *(ca.vec(power) for power in powers[:-1]),
                       ca.vertcat(ca.DM.zeros(n * n, 1), fourth[n * n:]))
    last = TAYLOR_DEGREE // TAYLOR_BLOCK
    coefficients = np.zeros((TAYLOR_BLOCK + 1, last + 1))
    for j in range(last + 1):
        for i in range(TAYLOR_BLOCK + 1):
            # the block's own terms c_(4j+i) X^i, i < 4, and c_(4j+4) [0 Q4] from X^4's step
            degree = TAYLOR_BLOCK * j + i
            if degree <= TAYLOR_DEGREE and (i < TAYLOR_BLOCK or j < last):
                coefficients[i, j] = TAYLOR_COEFFICIENTS[degree]
    blocks = terms @ ca.DM(coefficients)
    step = powers[-1][:, :n]
    horner = ca.reshape(blocks[:, last], n, width)
    for j in reversed(range(last)):
        horner = ca.mac(step, horner, ca.reshape(blocks[:, j], n, width))
    phi, gamma = horner[:, :n], horner[:, n:]
    for _ in range(squarings):
        phi, gamma = phi @ phi, ca.mac(phi, gamma, gamma)
    return phi, gamma


def zoh_function(n_states: int, n_columns: int, dt: float, squarings: int) -> ca.Function:
    """``zoh`` as a Function of matrix operations that callers keep as one call, never inlined.

    Its C is loops over dense products (dense: at -O3 they vectorize). Inlined into scalar SX code
    it is ~10^5 straight-line instructions (14 states): as fast in a hot loop, but the rest of a
    control step evicts it from the instruction cache, and cold it runs several times slower.
    """
    a, b = ca.MX.sym("A", n_states, n_states), ca.MX.sym("B", n_states, n_columns)
    return ca.Function("zoh", [a, b], list(zoh(a, b, dt, squarings)), ["A", "B"], ["Ad", "Gamma"],
                       {"never_inline": True})


# zoh_response sums the exponential's Taylor series over substeps on which alpha(A h) is at most
# this: the largest term, about alpha^4 / 4!, stays near 10 x the state, so rounding near 10 eps.
RESPONSE_STEP_NORM = 4.0


def response_steps(norm_bound: float) -> tuple[int, int]:
    """(substeps, degree) for ``zoh_response`` of an A dt whose ``alpha_norm`` is at most
    ``norm_bound``: substeps of alpha at most RESPONSE_STEP_NORM, each summed to the degree whose
    next term, alpha^(m+1) / (m+1)!, is below the unit roundoff."""
    if not (np.isfinite(norm_bound) and norm_bound >= 0):
        raise ValueError(f"norm bound must be finite and non-negative, got {norm_bound}")
    substeps = max(1, math.ceil(norm_bound / RESPONSE_STEP_NORM))
    alpha = norm_bound / substeps
    degree, term = 1, alpha
    while term > 2.0 ** -53:
        degree += 1
        term *= alpha / degree
    return substeps, degree - 1


def zoh_response(a, g, x0, dt: float, substeps: int, degree: int):
    """x(dt) of xdot = A x + g from x(0) = x0 with g held, for any CasADi type: the hold's one-step
    prediction Ad x0 + Bd u + cd (g = B u + w) without forming Ad. Each substep h adds the terms
    h^k / k! A^(k-1) (A x + g), k = 1 .. degree: matrix-vector products, O(n^2) each where the
    hold's matrix products are O(n^3)."""
    h = dt / substeps
    x = x0
    for _ in range(substeps):
        term = h * (a @ x + g)
        total = x + term
        for k in range(2, degree + 1):
            term = (h / k) * (a @ term)
            total = total + term
        x = total
    return x


def zoh_response_function(n_states: int, dt: float, substeps: int, degree: int) -> ca.Function:
    """``zoh_response`` as one Function of matrix-vector products, never inlined (as ``zoh_function``)."""
    a, g, x0 = ca.MX.sym("A", n_states, n_states), ca.MX.sym("g", n_states), ca.MX.sym("x0", n_states)
    return ca.Function("zoh_response", [a, g, x0], [zoh_response(a, g, x0, dt, substeps, degree)],
                       ["A", "g", "x0"], ["x1"], {"never_inline": True})


def zoh_affine(a, b, w, hold: ca.Function):
    """(Ad, Bd, cd) of xdot = A x + B u + w with u and w held over the step, by one call of
    ``hold`` (``zoh_function`` or its compiled C, for any CasADi type, numeric included)."""
    m = b.shape[1]
    ad, gamma = hold(ca.densify(a), ca.densify(ca.horzcat(b, w)))
    return ad, gamma[:, :m], gamma[:, m]
