"""The controller FMU through FMPy: it validates, runs, refuses bad parameters, and its
state (predictor and MPC included) saves and restores bit for bit."""

import math
import zipfile

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave

from conftest import InstanceLog, fmu_file

H = 0.0005


@pytest.fixture(scope="module")
def ctrl(tmp_path_factory):
    path = fmu_file("armc_controller")
    d = tmp_path_factory.mktemp("armc_controller")
    with zipfile.ZipFile(path) as z:
        z.extractall(d)
        assert "resources/heart_default.csv" in z.namelist()
    return read_model_description(str(path)), d


def make(ctrl, name):
    md, d = ctrl
    log = InstanceLog(name)
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=str(d), modelIdentifier="armc_controller", instanceName=name)
    fmu.instantiate(callbacks=log.callbacks)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    return fmu, vr, log


def drive(fmu, vr, k0, n):
    """Feed a heart-like POI and a still robot; return tau per step."""
    poi = [vr[f"poi[{i}]"] for i in (1, 2, 3)]
    tau = [vr[f"tau[{i}]"] for i in (1, 2, 3)]
    out = []
    for k in range(k0, k0 + n):
        t = k * H
        fmu.setReal(poi, [2 * math.sin(4 * math.pi * t), 3 * math.cos(4 * math.pi * t), 0.5])
        fmu.doStep(t, H)
        out.append(fmu.getReal(tau))
    return np.array(out)


@pytest.mark.parametrize("reference", ["rls-correlated", "exact", "fourier-ekf"])
def test_state_round_trip(ctrl, reference):
    fmu, vr, _ = make(ctrl, f"ctrl-{reference}")
    fmu.setupExperiment()
    fmu.enterInitializationMode()
    fmu.setString([vr["reference"]], [reference])
    fmu.exitInitializationMode()
    drive(fmu, vr, 0, 1500)
    state = fmu.getFMUstate()
    blob = fmu.serializeFMUstate(state)
    first = drive(fmu, vr, 1500, 300)
    fmu.setFMUstate(state)
    np.testing.assert_array_equal(first, drive(fmu, vr, 1500, 300))
    fmu.setFMUstate(fmu.deSerializeFMUstate(blob))
    np.testing.assert_array_equal(first, drive(fmu, vr, 1500, 300))
    assert np.all(np.isfinite(first)) and np.abs(first).max() > 0
    fmu.freeInstance()


def test_bad_parameters_are_refused(ctrl):
    fmu, vr, log = make(ctrl, "ctrl-bad")
    fmu.setupExperiment()
    fmu.enterInitializationMode()
    with pytest.raises(FMICallException):
        fmu.setReal([vr["memory"]], [0.0])
    fmu.setString([vr["reference"]], ["oracle"])
    with pytest.raises(FMICallException):
        fmu.exitInitializationMode()
    assert "unknown predictor" in log.text()
    fmu.freeInstance()


def test_mpc_constraints_are_a_name_the_fmu_knows(ctrl):
    """`mpc_constraints` takes first or horizon; another name is refused when the
    controller is built, with a logged reason, and joint_margin outside [0, 0.3] at set."""
    fmu, vr, log = make(ctrl, "ctrl-constraints")
    fmu.setupExperiment()
    fmu.enterInitializationMode()
    assert fmu.getString([vr["mpc_constraints"]]) == [b"first"]
    with pytest.raises(FMICallException):
        fmu.setReal([vr["joint_margin"]], [0.5])
    fmu.setString([vr["mpc_constraints"]], ["all"])
    with pytest.raises(FMICallException):
        fmu.exitInitializationMode()
    assert 'mpc_constraints = "all": expected first or horizon' in log.text(), log.text()
    fmu.freeInstance()
    fmu, vr, _ = make(ctrl, "ctrl-horizon")
    fmu.setupExperiment()
    fmu.enterInitializationMode()
    fmu.setString([vr["mpc_constraints"]], ["horizon"])
    fmu.setReal([vr["step"]], [H])
    fmu.exitInitializationMode()
    drive(fmu, vr, 0, 20)
    fmu.freeInstance()


def test_the_published_torque_plan_starts_with_tau(ctrl):
    """tau_plan[k,i] is the MPC's plan (what a plant behind a delayed link plays by
    age): its first element is tau itself, the later ones differ as the plan moves."""
    fmu, vr, _ = make(ctrl, "plan")
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.setReal([vr["step"], vr["mpc_dt"]], [H, 0.002])
    fmu.exitInitializationMode()
    # Before the first step: a safe hold, gravity compensation at q = 0, over the plan.
    hold = fmu.getReal([vr[f"tau[{i}]"] for i in (1, 2, 3)])
    assert any(abs(x) > 1e-3 for x in hold)
    assert fmu.getReal([vr[f"tau_plan[20,{i}]"] for i in (1, 2, 3)]) == hold
    tau = drive(fmu, vr, 0, 200)[-1]
    first = fmu.getReal([vr[f"tau_plan[1,{i}]"] for i in (1, 2, 3)])
    assert list(first) == list(tau)
    plan = np.array([fmu.getReal([vr[f"tau_plan[{k},{i}]"] for i in (1, 2, 3)]) for k in range(1, 21)])
    assert np.all(np.isfinite(plan)) and np.any(plan[1:] != plan[0])
    assert fmu.getReal([vr["plan_dt"], vr["plan_start"]]) == [0.002, 0.0]
    assert fmu.getInteger([vr["plan_len"]]) == [20]
    fmu.terminate()
    fmu.freeInstance()
