"""Offset-free MPC: the generated step's disturbance observer (codegen/symbolic.py's
external_torque, method.c.j2's observe_disturbance) estimates a constant joint torque from
outside the model, and the MPC predicting with it leaves no steady-state error. With a delay
between measurement and actuation, the step's delay compensation (input_delay_periods,
method.c.j2's state_ahead) plans from where the inputs on their way take the arm."""
import numpy as np
import pytest

from linmpc.runtime.plant import Plant

from conftest import robot


@pytest.mark.parametrize("name", ["baxter", "baxter7", "nightcrawler"])
def test_the_measured_external_torque_is_the_plants(name):
    """At rest and moving, one period of linmpc's plant under a constant external torque: the
    measurement (the period's mean acceleration at its midpoint) gives it back."""
    rob = robot(name)
    applied = np.linspace(0.5, 2.0, rob.n_joints) * np.where(np.arange(rob.n_joints) % 2, -1, 1)
    plant = Plant(rob.with_changes(external_torque=applied))
    x, u = rob.equilibrium()
    moving = x.copy()
    moving[:rob.n_joints] = 0.5
    for x0 in (x, moving):
        x1 = plant.step(x0, u)
        measured = np.array(rob.symbolic.external_torque(x0, x1, u)).ravel()
        assert np.max(np.abs(measured - applied)) < 5e-3, (measured, applied)
        # and none where there is none
        nominal = np.array(rob.symbolic.external_torque(x0, Plant(rob).step(x0, u), u)).ravel()
        assert np.max(np.abs(nominal)) < 5e-3


@pytest.mark.builds_c
@pytest.mark.parametrize("method", ["ts", "fs", "ct"])
def test_the_observer_removes_a_constant_disturbance_in_closed_loop(method):
    from linmpc.runtime.controller import Controller
    from linmpc.runtime.studies.closed_loop import run_closed_loop
    rob = robot("baxter")
    applied = 0.3 * rob.effort_limit * np.array([1.0, -1.0, 1.0])
    plant = Plant(rob.with_changes(external_torque=applied))
    controller = Controller(rob, method)
    goal = rob.q_start + 0.2
    end_error = {}
    for gain in (0.0, 0.3):
        controller.set_params(disturbance_observer_gain=gain)
        run = run_closed_loop(controller, plant, rob.q_start, goal, 2.0)
        end_error[gain] = float(np.max(np.abs(np.rad2deg(run.q[-1] - goal))))
    estimate = controller.parameters()["external_torque"]
    assert end_error[0.0] > 0.3 and end_error[0.3] < 0.01, end_error
    assert np.max(np.abs(estimate - applied)) < 1e-2 * np.max(np.abs(applied))
    controller.reset()                    # the observer on: its estimate forgotten
    assert np.all(controller.parameters()["external_torque"] == 0.0)
    controller.set_params(disturbance_observer_gain=0.0, external_torque=applied)
    controller.reset()                    # off: a torque the user set stays
    assert np.all(controller.parameters()["external_torque"] == applied)


def test_the_delay_compensations_prediction_is_the_plants():
    """next_state, the step's prediction one period on, is linmpc's plant's RK4 (its substeps),
    at the robot's parameters and at changed ones."""
    for name in ("baxter", "nightcrawler"):
        rob = robot(name)
        rng = np.random.default_rng(1)
        x, u = rob.equilibrium()
        x, u = x + 0.1 * rng.standard_normal(x.size), u + 0.1 * rng.standard_normal(u.size)
        heavier = rob.with_changes(mass_scale=np.full(rob.n_joints, 1.5))
        for model in (rob, heavier):
            p = rob.symbolic.parameters.vector(**{k: model.body_parameters[k] for k in ("mass_scale",)})
            predicted = np.array(rob.symbolic.next_state(x, u, p)).ravel()
            assert np.max(np.abs(predicted - Plant(model).step(x, u))) < 1e-12


@pytest.mark.builds_c
@pytest.mark.parametrize("method", ["ts", "ct"])
def test_the_step_compensates_a_delay_of_whole_periods(method):
    """Told the loop's delay of d periods, the C step plans from where the inputs on their way take
    the arm: against the model's own plant the delayed loop is the undelayed one d periods later,
    to rounding; untold, the delay leaves it off that path (and CT short of its goal)."""
    from linmpc.runtime.controller import Controller
    from linmpc.runtime.loop_effects import LoopEffects
    from linmpc.runtime.studies.closed_loop import run_closed_loop
    rob = robot("baxter")
    plant, goal, d = Plant(rob), rob.q_start + 0.2, 2
    controller = Controller(rob, method)
    undelayed = run_closed_loop(controller, plant, rob.q_start, goal, 1.0)
    runs = {}
    for told in (0, d):
        controller.set_params(input_delay_periods=told)
        runs[told] = run_closed_loop(controller, plant, rob.q_start, goal, 1.0, effects=LoopEffects(delay_periods=d))
    later = undelayed.q[:len(undelayed.t) - d]
    assert np.max(np.abs(runs[d].q[d:] - later)) < 1e-9
    assert np.max(np.abs(runs[0].q[d:] - later)) > 1e-2
    with pytest.raises(ValueError, match="input_delay_periods counts periods: a whole number, got 1.5"):
        controller.set_params(input_delay_periods=1.5)
    with pytest.raises(ValueError, match=r"outside its range \[0, 4\]"):
        controller.set_params(input_delay_periods=5)


@pytest.mark.builds_c
def test_offset_free_mpc_holds_nightcrawler_with_heavier_links():
    """Nightcrawler carries its own weight: 30 % heavier links than the model are a constant
    torque, which leaves each method degrees short without the observer and within 0.1 deg with it."""
    from linmpc.runtime.studies.steps import run_steps, step_tests
    rob = robot("nightcrawler")
    tests = step_tests(rob)[:1]
    heavier = rob.with_changes(mass_scale=1.3)
    for gain, bound in ((0.0, None), (0.3, 0.1)):
        runs = run_steps(rob, ["ts", "fs", "ct"], tests, 6.0, plant_robot=heavier, observer_gain=gain)
        for method, (run,) in runs.items():
            error = float(np.max(np.abs(np.rad2deg(run.q[-1] - run.q_goal))))
            assert (error > 2.0) if bound is None else (error < bound), (method, gain, error)


def test_the_friction_option_is_the_stribeck_law():
    """linmpc's plant with friction: the law by hand at rest, at the Stribeck velocity and
    sliding fast, and the plant's acceleration changed by M^-1 of it."""
    from linmpc.runtime.plant import Friction
    rob = robot("baxter")
    friction = Friction(rob)
    assert np.allclose(friction.coulomb, 0.02 * rob.effort_limit)      # baxter's URDF gives none
    assert np.allclose(friction.static, 1.5 * friction.coulomb)
    v_s, v_e = Friction.STRIBECK_VELOCITY, Friction.SMOOTHING_VELOCITY
    qd = np.array([0.0, v_s, -10.0])
    expected = [0.0, -(friction.coulomb[1] + 0.5 * friction.coulomb[1] / np.e) * np.tanh(v_s / v_e),
                friction.coulomb[2] * np.tanh(10.0 / v_e)]
    assert np.allclose(friction.torque(qd), expected, rtol=1e-12, atol=0)
    plant = Plant(rob, options=("friction",))
    wrist = robot("baxter7")           # light links: the law's slope at rest takes more RK4 steps
    assert Plant(wrist, options=("friction",)).substeps > Plant(wrist).substeps
    x, u = rob.equilibrium()
    x[:3] = qd
    change = plant.dynamics(x, u)[:3] - rob.dynamics(x, u)[:3]
    assert np.allclose(rob.mass_matrix(x[3:6]) @ change, friction.torque(qd), atol=1e-9)


def test_the_chamber_stiffness_option_grows_with_the_pressures():
    """linmpc's plant with chamber-stiffness=C: the torque -C q (gamma+ p+ + gamma- p-) by hand,
    the acceleration changed by M^-1 of it, none at q = 0; an arm without chambers refuses it."""
    from linmpc.runtime.plant import PlantOptionError
    rob = robot("nightcrawler")
    n = rob.n_joints
    x, u = rob.equilibrium(np.deg2rad([20.0, -10.0, 30.0]))
    values = rob.actuation.values
    by_hand = -0.25 * x[n:2 * n] * (values["gamma_plus"] * x[2 * n:3 * n] + values["gamma_minus"] * x[3 * n:])
    plant = Plant(rob, options=("chamber-stiffness=0.25",))
    change = plant.dynamics(x, u)[:n] - rob.dynamics(x, u)[:n]
    assert np.allclose(rob.mass_matrix(x[n:2 * n]) @ change, by_hand, atol=1e-9)
    assert np.all(np.abs(by_hand) > 1.0)                 # N*m: a stiffness the model does not have
    rest, u_rest = rob.equilibrium(np.zeros(n))
    assert np.allclose(plant.dynamics(rest, u_rest), rob.dynamics(rest, u_rest), atol=1e-12)
    with pytest.raises(PlantOptionError, match="baxter's impedance actuation has no pressure chambers"):
        Plant(robot("baxter"), options=("chamber-stiffness=0.25",))


@pytest.mark.builds_c
def test_offset_free_mpc_reaches_nightcrawlers_goals_through_friction():
    """With friction TS stops over a degree short of the goal; with the observer, a tenth of that
    and within 0.2 deg at the end of the 4 s test (the heavier-links test above runs every
    method; `linmpc steps nightcrawler --plant-option friction --observer-gain 0.3` runs all
    three through friction: 0.07-0.15 deg)."""
    from linmpc.runtime.plants import PlantChoice
    from linmpc.runtime.studies.steps import run_steps, step_tests
    rob = robot("nightcrawler")
    tests = step_tests(rob)[:1]
    rubbing = PlantChoice("linmpc", options=("friction",))
    errors = {}
    for gain in (0.0, 0.3):
        runs = run_steps(rob, ["ts"], tests, 4.0, plant=rubbing, observer_gain=gain)
        errors[gain] = {method: float(np.max(np.abs(np.rad2deg(run.q[-1] - run.q_goal))))
                        for method, (run,) in runs.items()}
    for method, off in errors[0.0].items():
        on = errors[0.3][method]
        assert off > 1.0 and on < 0.2 and on < 0.1 * off, (method, off, on)
