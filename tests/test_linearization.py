"""TS, FS and CT linearizations and the zero-order-hold discretization (paper Sec. IV)."""
import math
import subprocess

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest
import scipy.linalg

from linmpc.codegen.build import BuildError, compiler, library_name
from linmpc.codegen.compiled_kernel import (CASADI_DENSE_PRODUCT, TILED_MIN_ROWS, compiled_kernel, copy_kernel,
                                            kernel_folder, kernel_name, kernels_called, with_tiled_products)
from linmpc.codegen.discretization import (SCALED_NORM_LIMIT, alpha_norm, response_steps, squarings_for,
                                           zoh, zoh_affine, zoh_function, zoh_response)
from linmpc.codegen.linearization import make_linearization
from linmpc.codegen.methods import BUILTIN as METHODS
from linmpc.runtime.plant import Plant

from conftest import PAPER_ROBOTS, cpu_runs_avx2_fma, random_states, robot

_lin = {}


def lin(name, method):
    if (name, method) not in _lin:
        _lin[name, method] = make_linearization(robot(name), method)
    return _lin[name, method]


def off_rest(rob, seed=0, speed=1.0):
    """A state away from equilibrium: moving, displaced, and an input that is not the holding one."""
    rng = np.random.default_rng(seed)
    x, u = rob.equilibrium()
    n = rob.n_joints
    x[:n] = rng.uniform(-speed, speed, n)
    x[n:2 * n] += rng.uniform(-0.3, 0.3, n)
    if rob.n_states > 2 * n:
        x[2 * n:] += rng.uniform(-20, 20, rob.n_states - 2 * n)
        u = u + rng.uniform(-30, 30, rob.n_inputs)
    else:
        u = u + rng.uniform(-0.2, 0.2, rob.n_inputs)
    return x, u


# --- discretization ---------------------------------------------------------------------

@pytest.mark.parametrize("norm", [0.05, 0.7, 3.0, 12.0, 50.0])
def test_zoh_matches_scipy_on_random_matrices(norm):
    rng = np.random.default_rng(int(norm * 10))
    n, m = 9, 4
    a, b = rng.normal(size=(n, n)), rng.normal(size=(n, m))
    aug = np.block([[a, b], [np.zeros((m, n + m))]])
    dt = norm / np.abs(aug).sum(0).max()
    # the squarings from alpha_4, the bound the generator uses (never above the 1-norm's)
    assert alpha_norm(aug * dt) <= norm * (1 + 1e-12)
    ad, bd = zoh(ca.DM(a), ca.DM(b), dt, squarings_for(alpha_norm(aug * dt)))
    expected = scipy.linalg.expm(aug * dt)
    scale = max(1.0, np.abs(expected).max())
    assert np.abs(np.array(ad) - expected[:n, :n]).max() / scale < 1e-12
    assert np.abs(np.array(bd) - expected[:n, n:]).max() / scale < 1e-12


@pytest.mark.parametrize("norm", [5.0, 20.0, 50.0])
def test_zoh_matches_scipy_on_stiff_matrices(norm):
    """Stable, stiff: eigenvalues spread over three decades, like a light wrist with damping."""
    rng = np.random.default_rng(3)
    n, m = 8, 3
    basis = np.linalg.qr(rng.normal(size=(n, n)))[0]
    a = basis @ np.diag(-np.logspace(0, 3, n)) @ basis.T
    b = rng.normal(size=(n, m))
    aug = np.block([[a, b], [np.zeros((m, n + m))]])
    dt = norm / np.abs(aug).sum(0).max()
    ad, bd = zoh(ca.DM(a), ca.DM(b), dt, squarings_for(alpha_norm(aug * dt)))
    expected = scipy.linalg.expm(aug * dt)
    assert np.abs(np.array(ad) - expected[:n, :n]).max() < 1e-12
    assert np.abs(np.array(bd) - expected[:n, n:]).max() < 1e-12


def test_zoh_affine_is_input_held_over_step():
    rng = np.random.default_rng(5)
    a, b, w = rng.normal(size=(4, 4)), rng.normal(size=(4, 2)), rng.normal(size=(4, 1))
    ad, bd, cd = zoh_affine(ca.DM(a), ca.DM(b), ca.DM(w), zoh_function(4, 3, 0.1, 2))
    expected = scipy.linalg.expm(np.block([[a, b, w], [np.zeros((3, 7))]]) * 0.1)
    assert np.allclose(np.array(cd).ravel(), expected[:4, 6], atol=1e-13)


@pytest.mark.parametrize("norm", [0.05, 0.7, 3.0, 12.0, 50.0])
def test_zoh_response_is_the_holds_one_step_prediction(norm):
    """x(dt) by matrix-vector products equals expm's prediction, for the norms the squarings
    allow (the bound response_steps is given) and stiff matrices as well."""
    rng = np.random.default_rng(int(norm * 10) + 1)
    n = 9
    for a in (rng.normal(size=(n, n)),
              np.linalg.qr(rng.normal(size=(n, n)))[0] @ np.diag(-np.logspace(0, 3, n))
              @ np.linalg.qr(rng.normal(size=(n, n)))[0].T):
        g, x0 = rng.normal(size=n), rng.normal(size=n)
        aug = np.block([[a, g[:, None]], [np.zeros((1, n + 1))]])
        dt = norm / np.abs(aug).sum(0).max()
        substeps, degree = response_steps(SCALED_NORM_LIMIT * 2.0 ** squarings_for(alpha_norm(aug * dt)))
        x1 = np.array(zoh_response(ca.DM(a), ca.DM(g), ca.DM(x0), dt, substeps, degree)).ravel()
        expected = scipy.linalg.expm(aug * dt) @ np.append(x0, 1.0)
        assert np.abs(x1 - expected[:n]).max() / max(1.0, np.abs(expected).max()) < 1e-12


def test_response_steps_sum_to_the_unit_roundoff():
    for bound in (0.0, 0.5, 4.0, 16.0, 100.0):
        substeps, degree = response_steps(bound)
        alpha = bound / substeps
        assert alpha <= 4.0
        assert alpha ** (degree + 1) / math.factorial(degree + 1) <= 2.0 ** -53
    with pytest.raises(ValueError, match="finite and non-negative"):
        response_steps(float("nan"))


@pytest.mark.parametrize("method", list(METHODS))
def test_zoh_is_one_call_of_its_compiled_c(method):
    """Every method's model calls the hold once, as an external of its own C (compiled at -O3
    apart from the scalar QP data), and that C equals the hold written out in SX."""
    rob = robot("baxter7")
    lin = make_linearization(rob, method)
    f = lin.function
    calls = [k for k in range(f.n_instructions()) if f.instruction_id(k) == ca.OP_CALL]
    assert len(calls) == 1
    assert kernels_called([f], library_name(rob.name)) == [
        kernel_name(library_name(rob.name), zoh_function(rob.n_states, rob.n_inputs + 1, rob.dt,
                                                         lin.squarings))]
    a, b, w = (ca.SX.sym(name, *shape) for name, shape in
               (("a", (rob.n_states,) * 2), ("b", (rob.n_states, rob.n_inputs)), ("w", (rob.n_states, 1))))
    called = ca.Function("called", [a, b, w], list(lin.discretize(a, b, w)))
    phi, gamma = zoh(a, ca.horzcat(b, w), rob.dt, lin.squarings)
    inlined = ca.Function("inlined", [a, b, w], [phi, gamma[:, :rob.n_inputs], gamma[:, rob.n_inputs]])
    x = random_states(rob, 1, seed=8)[0]
    continuous = [np.array(v, dtype=float) for v in rob.symbolic.state_space(x)]
    for got, expected in zip(called(*continuous), inlined(*continuous)):
        assert np.allclose(np.array(got), np.array(expected), rtol=1e-13, atol=1e-14)


def test_compiled_kernel_is_cached_by_its_code(tmp_path, monkeypatch):
    """One compile per kernel; another dt is another hold (another digest, another symbol)."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    first = compiled_kernel("linmpc_test", zoh_function(3, 2, 0.01, 1))
    library = next((tmp_path / "linmpc" / "kernels").glob("*/*.so"))
    stamp = library.stat().st_mtime_ns
    assert compiled_kernel("linmpc_test", zoh_function(3, 2, 0.01, 1)).name() == first.name()
    assert library.stat().st_mtime_ns == stamp
    assert compiled_kernel("linmpc_test", zoh_function(3, 2, 0.02, 1)).name() != first.name()
    assert not list((tmp_path / "linmpc" / "kernels").glob(".*"))      # no half-written folder


# (rows, inner, columns): tiles with row remainders (19: 3 rows past the pairs of vectors of 4,
# 1 past those of 2) and 0, 1, 2 or 3 columns left, a matrix-vector product, one below the tiled
# size (CasADi's loop), one row past a pair of vectors (9), baxter7's hold (14: a vector of 4 and
# 2 rows left), rows that leave one vector of 4 (the 14-joint hold's 28) and the 20-joint hold's
@pytest.mark.parametrize("shape", [(19, 7, 5), (19, 7, 6), (19, 7, 8), (TILED_MIN_ROWS, 3, 1),
                                   (TILED_MIN_ROWS + 1, 4, 5),
                                   (TILED_MIN_ROWS - 1, 6, 9), (14, 9, 7), (28, 5, 11),
                                   (40, 40, 61)])
def test_tiled_dense_product_gives_casadis_numbers(shape, tmp_path):
    """A kernel's dense products, in register tiles, add the same terms in the same order as
    CasADi's loop: the same numbers as CasADi's own evaluation, at -O1 (the user cache) and
    at -O3 (a generated folder's flags); the kernel's AVX2/FMA build (copy_kernel's
    <kernel>_avx2_fma.c) the same up to FMA's rounding."""
    rows, inner, columns = shape
    x, y, z = (ca.MX.sym(n, *s) for n, s in (("x", (rows, inner)), ("y", (inner, columns)),
                                                ("z", (rows, columns))))
    product = ca.Function("product", [x, y, z], [z + x @ y], {"never_inline": True})
    rng = np.random.default_rng(rows)
    values = [rng.normal(size=(rows, inner)), rng.normal(size=(inner, columns)),
              rng.normal(size=(rows, columns))]
    expected = np.array(product(*values))
    kernel = compiled_kernel("linmpc_test", product)
    assert np.array_equal(np.array(kernel(*values)), expected)
    source = kernel_folder(kernel.name()) / f"{kernel.name()}.c"
    # the tiled product replaced CasADi's (which it calls below TILED_MIN_ROWS)
    assert "casadi_mtimes_dense_loop(x, nrow_x" in source.read_text()
    o3 = tmp_path / f"lib{kernel.name()}.so"
    subprocess.run([*compiler(), "-O3", "-fPIC", "-shared", str(source), "-o", str(o3), "-lm"],
                   check=True)
    assert np.array_equal(np.array(ca.external(kernel.name(), str(o3))(*values)), expected)
    assert np.allclose(expected, values[2] + values[0] @ values[1], rtol=1e-13, atol=1e-13)
    if cpu_runs_avx2_fma():
        folder = tmp_path / "casadi"
        folder.mkdir()
        copy_kernel(kernel.name(), folder, "isa_now")
        variant = f"{kernel.name()}_avx2_fma"
        built = tmp_path / f"lib{variant}.so"
        subprocess.run([*compiler(), "-O3", "-fPIC", "-shared", str(folder / f"{variant}.c"), "-o",
                        str(built), "-lm"], check=True)
        assert np.allclose(np.array(ca.external(variant, str(built))(*values)), expected,
                           rtol=1e-13, atol=1e-13)


def test_a_dense_product_other_than_casadis_is_refused():
    code = CASADI_DENSE_PRODUCT.replace("casadi_int tr", "casadi_int transpose") + "}\n"
    with pytest.raises(BuildError, match="casadi_mtimes_dense"):
        with_tiled_products(code + "casadi_mtimes_dense(a, 1, 1, b, 1, c, 0);\n")


def test_squarings_rejects_bad_bound():
    with pytest.raises(ValueError, match="norm bound"):
        squarings_for(float("nan"))


# --- the methods ---------------------------------------------------------------------------

@pytest.mark.parametrize("name", PAPER_ROBOTS)
def test_ts_and_fs_agree_at_equilibrium(name):
    """At rest, TS and FS coincide except for the gravity stiffness that TS differentiates."""
    rob = robot(name)
    x, u = rob.equilibrium()
    (ad_ts, bd_ts, c_ts), = lin(name, "ts").evaluate(x, u)
    (ad_fs, bd_fs, c_fs), = lin(name, "fs").evaluate(x, u)
    # both predict that the arm stays at rest
    assert np.allclose(ad_ts @ x + bd_ts @ u + c_ts, x, atol=1e-9)
    assert np.allclose(ad_fs @ x + bd_fs @ u + c_fs, x, atol=1e-9)
    assert np.allclose(bd_ts, bd_fs, atol=1e-12)
    if rob.actuation.gravity_compensated:
        assert np.allclose(ad_ts, ad_fs, atol=1e-12)
        assert np.allclose(c_ts, c_fs, atol=1e-12)
    else:
        # continuous difference: only the q-columns of the acceleration rows, -M^-1 dG/dq
        n = rob.n_joints
        _, jx, _ = (np.array(v) for v in lin(name, "ts").continuous(x, u))
        a_fs, _, _ = (np.array(v) for v in rob.symbolic.state_space(x))
        diff = jx - a_fs
        data = rob.pinocchio_model.createData()
        dg_dq = pin.computeGeneralizedGravityDerivatives(rob.pinocchio_model, data, x[n:2 * n])
        expected = -np.linalg.solve(rob.mass_matrix(x[n:2 * n]), dg_dq)
        assert np.allclose(diff[:n, n:2 * n], expected, atol=1e-9)
        diff[:n, n:2 * n] = 0
        assert np.max(np.abs(diff)) < 1e-9


@pytest.mark.parametrize("name", PAPER_ROBOTS)
def test_ct_blocks_are_entries_of_discrete_fs_model(name):
    rob = robot(name)
    ct, fs = lin(name, "ct"), lin(name, "fs")
    for seed in range(5):
        x, u = off_rest(rob, seed)
        (ad, bd, _), = fs.evaluate(x, u)
        blocks = ct.evaluate(x, u)
        assert len(blocks) == rob.n_joints
        for i, (a_i, b_i, _) in enumerate(blocks):
            s, inputs = ct.joint_indices(i)
            assert list(s) == [i + k * rob.n_joints for k in range(len(s))]
            assert np.array_equal(a_i, ad[np.ix_(s, s)])
            assert np.array_equal(b_i, bd[np.ix_(s, inputs)])


@pytest.mark.parametrize("name", PAPER_ROBOTS)
def test_ctj_holds_each_joint_alone_and_predicts_the_first_step_as_the_arm(name):
    """CT-J: joint i's Ad_i, Bd_i are the exponential of its own rows and columns of the
    continuous model, and from (x0, u0) its one-step prediction is the arm's (FS's, as CT's)."""
    rob = robot(name)
    ctj = make_linearization(rob, "ctj")
    for seed in range(3):
        x, u = off_rest(rob, seed)
        a, b, _ = (np.array(v, dtype=float) for v in rob.symbolic.state_space(x))
        (ad, bd, cd), = lin(name, "fs").evaluate(x, u)
        x1 = ad @ x + bd @ u + cd
        for i, (a_i, b_i, d_i) in enumerate(ctj.evaluate(x, u)):
            s, inputs = ctj.joint_indices(i)
            ns = len(s)
            own = scipy.linalg.expm(np.block([[a[np.ix_(s, s)], b[np.ix_(s, inputs)]],
                                              [np.zeros((len(inputs), ns + len(inputs)))]]) * rob.dt)
            assert np.allclose(a_i, own[:ns, :ns], rtol=1e-12, atol=1e-13)
            assert np.allclose(b_i, own[:ns, ns:], rtol=1e-12, atol=1e-13)
            scale = max(1.0, np.abs(x1[s]).max())
            assert np.abs(a_i @ x[s] + b_i @ u[inputs] + d_i - x1[s]).max() / scale < 1e-12


@pytest.mark.parametrize("name", PAPER_ROBOTS)
def test_exact_jacobian_matches_central_differences(name):
    rob = robot(name)
    ts = lin(name, "ts")
    for seed in range(5):
        x, u = off_rest(rob, seed)
        _, jx, ju = (np.array(v) for v in ts.continuous(x, u))
        for wrt, exact in ((0, jx), (1, ju)):
            numeric = np.empty_like(exact)
            base = (x, u)[wrt]
            for k in range(base.size):
                h = 1e-5 * max(1.0, abs(base[k]))
                plus, minus = [x.copy(), u.copy()], [x.copy(), u.copy()]
                plus[wrt][k] += h
                minus[wrt][k] -= h
                numeric[:, k] = (rob.dynamics(*plus) - rob.dynamics(*minus)) / (2 * h)
            assert np.max(np.abs(exact - numeric)) / np.max(np.abs(exact)) < 1e-6


@pytest.mark.parametrize("name", ["baxter", "baxter7"])
def test_exact_jacobian_matches_pinocchio_aba_derivatives(name):
    """Impedance: f = ABA(q, qd, Kp(u - q) - Kd qd), so df/dq = dABA/dq - dABA/dtau Kp, etc."""
    rob = robot(name)
    ts = lin(name, "ts")
    n = rob.n_joints
    model = rob.pinocchio_model.copy()
    model.gravity = pin.Motion.Zero()
    data = model.createData()
    kp, kd = np.diag(rob.actuation.kp), np.diag(rob.actuation.kd)
    for seed in range(5):
        x, u = off_rest(rob, seed)
        qd, q = x[:n], x[n:]
        tau = rob.actuation.joint_torque(q, qd, np.zeros(0), u)
        pin.computeABADerivatives(model, data, q, qd, tau)
        minv = np.triu(data.Minv) + np.triu(data.Minv, 1).T
        expected_dq = data.ddq_dq - minv @ kp
        expected_dqd = data.ddq_dv - minv @ kd
        _, jx, ju = (np.array(v) for v in ts.continuous(x, u))
        assert np.allclose(jx[:n, n:], expected_dq, rtol=1e-9, atol=1e-9)
        assert np.allclose(jx[:n, :n], expected_dqd, rtol=1e-9, atol=1e-9)
        assert np.allclose(ju[:n], minv @ kp, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("scheme", ["forward", "central"])
def test_finite_difference_jacobians_are_close_to_exact(scheme):
    rob = robot("baxter")
    exact = lin("baxter", "ts")
    numeric = make_linearization(rob, "ts", jacobian=scheme)
    x, u = off_rest(rob, 1)
    _, jx_e, _ = (np.array(v) for v in exact.continuous(x, u))
    _, jx_n, _ = (np.array(v) for v in numeric.continuous(x, u))
    tol = {"forward": 1e-6, "central": 1e-9}[scheme]
    assert np.max(np.abs(jx_e - jx_n)) / np.max(np.abs(jx_e)) < tol


@pytest.mark.parametrize("name", ["baxter", "nightcrawler"])
def test_one_step_error_shrinks_at_the_expected_order(name):
    """TS matches the plant to O(dt^3) per step (exact derivative at x0); FS and CT to O(dt^2)."""
    base = robot(name)
    x, u = off_rest(base, 2, speed=2.0)
    dts = np.array([0.004, 0.002, 0.001])
    errors = {m: [] for m in METHODS}
    for dt in dts:
        rob = base.with_changes(dt=dt)
        truth = Plant(rob, substeps=64).step(x, u)
        for m in METHODS:
            blocks = make_linearization(rob, m).evaluate(x, u)
            lin_obj = _lin.get((name, m)) or make_linearization(base, m)
            pred = np.empty(rob.n_states)
            if m == "ct":
                for i, (a_i, b_i, d_i) in enumerate(blocks):
                    s, inputs = lin_obj.joint_indices(i)
                    pred[s] = a_i @ x[s] + b_i @ u[inputs] + d_i
            else:
                (ad, bd, cd), = blocks
                pred = ad @ x + bd @ u + cd
            errors[m].append(np.max(np.abs(pred - truth)))
    for m, expected_order in (("ts", 3), ("fs", 2), ("ct", 2)):
        slope = np.polyfit(np.log(dts), np.log(errors[m]), 1)[0]
        assert abs(slope - expected_order) < 0.3, (m, slope, errors[m])


def test_unknown_method_and_jacobian_are_named():
    with pytest.raises(ValueError, match="unknown linearization method 'xx'; known: ts, fs, ct"):
        make_linearization(robot("baxter"), "xx")
    with pytest.raises(ValueError, match="jacobian must be one of exact, forward, central"):
        make_linearization(robot("baxter"), "ts", jacobian="complex")


@pytest.mark.parametrize("name", ["baxter", "baxter7", "nightcrawler"])
def test_hold_stays_exact_at_the_corner_of_the_parameter_ranges(name):
    """The hold's squarings are chosen at generation from the defaults; at the corner of the
    run-time ranges that most enlarges ||A dt|| (masses and inertias at their lowest factor, every
    actuation parameter that enters the dynamics at its highest) it still equals scipy's expm of
    the augmented matrix to rounding."""
    import scipy.linalg
    rob = robot(name)
    fs = lin(name, "fs")
    layout = rob.symbolic.parameters
    corner = {"mass_scale": layout["mass_scale"].lower, "inertia_scale": layout["inertia_scale"].lower}
    corner.update({key: layout[key].upper for key, spec in rob.actuation.parameters.items()
                   if spec.enters_dynamics})
    for p in (layout.defaults, layout.vector(**corner)):
        for x, u in zip(*random_states(rob, 4, seed=11)):
            a, b, w = (np.array(v) for v in rob.symbolic.parametric["state_space"](x, p))
            m, k = a.shape[0], b.shape[1]
            augmented = np.zeros((m + k + 1, m + k + 1))
            augmented[:m, :m], augmented[:m, m:m + k], augmented[:m, -1] = a, b, w.ravel()
            exact = scipy.linalg.expm(augmented * rob.dt)
            (ad, bd, cd), = fs.evaluate(x, u, p)
            for got, want in ((ad, exact[:m, :m]), (bd, exact[:m, m:m + k]), (cd, exact[:m, -1])):
                assert np.max(np.abs(got - want)) <= 1e-12 * np.max(np.abs(want))
