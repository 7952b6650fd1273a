"""A method is one module: a toy fourth method, registered from the test folder, goes through
generation, a closed loop of its compiled C and the accuracy study, with nothing in linmpc
naming it."""
import numpy as np
import pytest

from linmpc.codegen import methods
from linmpc.codegen.mpc import build_problem
from linmpc.runtime.controller import Controller
from linmpc.runtime.plant import Plant
from linmpc.runtime.studies.accuracy import run_accuracy_study
from linmpc.runtime.studies.style import METHOD_COLORS, METHOD_LABELS

from conftest import robot
from toy_method import EulerFixedState


@pytest.fixture
def toy(monkeypatch):
    monkeypatch.setattr(methods, "_registered", {})    # this test's registry only
    methods.register(EulerFixedState)
    return EulerFixedState.name


def test_a_registered_method_runs_everywhere(toy, library):
    rob = robot("baxter")
    assert toy in methods.method_names()
    assert (METHOD_LABELS[toy], METHOD_COLORS[toy]) == ("Euler-MPC", "tab:purple")
    folder = library(rob, [build_problem(rob, toy)])
    controller = Controller(rob, toy, folder=folder, generate=False)
    assert controller.implementation == {"backend": "compiled", "solver": "daqp"}
    plant, (x, _) = Plant(rob), rob.equilibrium()
    goal = np.clip(rob.q_start + np.deg2rad(10.0), rob.q_lower, rob.q_upper)
    for _ in range(int(0.6 / rob.dt)):
        step = controller.step(x, goal)
        assert step.ok, step.status
        x = plant.step(x, step.u)
    assert np.max(np.abs(x[rob.n_joints:2 * rob.n_joints] - goal)) < np.deg2rad(0.5)
    study = run_accuracy_study(rob, duration=0.2).to_json()
    errors = {m: np.max(study["methods"][m]["rms_deg"]) for m in ("fs", toy)}
    assert errors[toy] > errors["fs"]          # Euler's hold is the worse prediction
    with pytest.raises(ValueError, match="is built in"):
        methods.register(type("Shadow", (EulerFixedState,), {"name": "fs"}))


def test_unknown_method_names_the_known_ones():
    with pytest.raises(ValueError, match=r"unknown linearization method 'tss' \(did you mean 'ts'\?\); known: ts, fs, ct"):
        methods.method_class("tss")
