"""The plant FMU through FMPy's low-level FMU2Slave: every bad path returns a status
and a log line, state save/restore reproduces trajectories bit for bit, and instances
do not share anything."""

import math

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from ctypes import byref

from fmpy.fmi2 import fmi2LastSuccessfulTime, fmi2Terminated, fmi2DoStepStatus

H = 0.0005
ERROR, DISCARD = 3, 2


def status_of(exc_info):
    return exc_info.value.status


def init(fmu, start=0.0):
    """setupExperiment, enterInitializationMode, exitInitializationMode."""
    fmu.setupExperiment(startTime=start)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()


def run(fmu, vr, n, t0=0.0, torque=None):
    """Step n times at 2 kHz with a deterministic torque profile; q and qd per step."""
    tau = [vr["tau[1]"], vr["tau[2]"], vr["tau[3]"]]
    out = [vr[f"{b}[{i}]"] for b in ("q", "qd") for i in (1, 2, 3)]
    rows = []
    t = t0
    for k in range(n):
        if torque is None:
            u = [0.05 * math.sin(7 * t), 0.1 * math.cos(5 * t), 0.02]
        else:
            u = torque(t)
        fmu.setReal(tau, u)
        fmu.doStep(t, H)
        t += H
        rows.append(fmu.getReal(out))
    return np.array(rows), t


def test_wrong_guid_is_refused_with_a_log_line(make_plant):
    with pytest.raises(Exception, match="instantiate"):
        make_plant(guid="{00000000-0000-0000-0000-000000000000}")


def test_wrong_guid_log_message(plant_md, plant_dir):
    from conftest import InstanceLog
    from fmpy.fmi2 import FMU2Slave

    rec = InstanceLog("bad")
    fmu = FMU2Slave(
        guid="{bad}",
        unzipDirectory=str(plant_dir),
        modelIdentifier="phantom_plant",
        instanceName="bad",
    )
    with pytest.raises(Exception):
        fmu.instantiate(callbacks=rec.callbacks)
    assert any("GUID" in m[3] and m[1] == ERROR for m in rec.messages), rec.messages
    fmu.freeLibrary()


def test_model_exchange_is_refused(make_plant, plant_md):
    from conftest import InstanceLog

    fmu, _ = make_plant()
    rec = InstanceLog("me")
    c = fmu.fmi2Instantiate(b"me", 0, plant_md.guid.encode(), b"", fmu.callbacks, 0, 0)
    assert c is None
    assert "Co-Simulation only" in rec.text()


def test_calls_out_of_order(make_plant, vr):
    fmu, rec = make_plant()
    with pytest.raises(FMICallException) as e:
        fmu.doStep(0.0, H)
    assert status_of(e) == ERROR
    with pytest.raises(FMICallException):
        fmu.getReal([vr["q[1]"]])  # not allowed in Instantiated
    with pytest.raises(FMICallException):
        fmu.exitInitializationMode()
    with pytest.raises(FMICallException):
        fmu.terminate()
    assert "illegal call sequence" in rec.text()
    # None of that broke the instance.
    init(fmu)
    fmu.doStep(0.0, H)
    fmu.terminate()
    with pytest.raises(FMICallException):
        fmu.doStep(H, H)


@pytest.mark.parametrize("h", [-H, 0.0, float("nan")])
def test_bad_step_size(make_plant, h):
    fmu, rec = make_plant()
    init(fmu)
    with pytest.raises(FMICallException) as e:
        fmu.doStep(0.0, h)
    assert status_of(e) == ERROR
    assert "step size" in rec.text()


def test_mismatched_communication_point_then_reset(make_plant, vr):
    fmu, rec = make_plant()
    init(fmu)
    fmu.doStep(0.0, H)
    with pytest.raises(FMICallException):
        fmu.doStep(0.1, H)
    assert "does not match" in rec.text()
    # The instance is in the error state now; only reset gets it going again.
    with pytest.raises(FMICallException):
        fmu.doStep(H, H)
    fmu.reset()
    init(fmu)
    fmu.doStep(0.0, H)
    assert fmu.getRealStatus(fmi2LastSuccessfulTime) == pytest.approx(H)


def test_out_of_range_parameter_is_refused_and_nothing_lost(make_plant, vr):
    fmu, rec = make_plant()
    with pytest.raises(FMICallException):
        fmu.setReal([vr["gravity"]], [100.0])
    with pytest.raises(FMICallException):
        fmu.setInteger([vr["substeps"]], [0])
    # A batch with one bad value applies none of it.
    with pytest.raises(FMICallException):
        fmu.setReal([vr["friction_viscous[1]"], vr["q_max[1]"]], [0.01, 7.0])
    assert "refused" in rec.text() and "outside" in rec.text()
    fmu.setupExperiment()
    fmu.enterInitializationMode()
    assert fmu.getReal([vr["gravity"]]) == [9.81]
    assert fmu.getInteger([vr["substeps"]]) == [4]
    assert fmu.getReal([vr["friction_viscous[1]"]]) == [0.0003]


def test_nan_input_is_refused_and_the_last_value_kept(make_plant, vr):
    fmu, rec = make_plant()
    init(fmu)
    fmu.setReal([vr["tau[1]"]], [0.1])
    for bad in (float("nan"), float("inf")):
        with pytest.raises(FMICallException):
            fmu.setReal([vr["tau[1]"]], [bad])
    assert fmu.getReal([vr["tau[1]"]]) == [0.1]
    assert "not a finite number" in rec.text()
    fmu.doStep(0.0, H)


def test_what_cannot_be_set(make_plant, vr):
    fmu, rec = make_plant()
    with pytest.raises(FMICallException):
        fmu.setReal([vr["q[1]"]], [0.1])  # an output
    with pytest.raises(FMICallException):
        fmu.setReal([9999], [0.1])  # no such variable
    init(fmu)
    with pytest.raises(FMICallException):
        fmu.setReal([vr["gravity"]], [1.0])  # fixed parameter after initialization
    with pytest.raises(FMICallException):
        fmu.setBoolean([vr["quantize"]], [False])
    text = rec.text()
    assert "cannot be set" in text and "no Real variable has value reference 9999" in text


def test_start_outside_the_joint_limits_fails_initialization(make_plant, vr):
    fmu, rec = make_plant()
    fmu.setReal([vr["q_start[2]"]], [1.5])  # q_max[2] is 1.2
    fmu.setupExperiment()
    fmu.enterInitializationMode()
    with pytest.raises(FMICallException):
        fmu.exitInitializationMode()
    assert "outside the joint limits" in rec.text()


def test_outputs_follow_parameters_during_initialization(make_plant, vr):
    fmu, _ = make_plant()
    fmu.setupExperiment()
    fmu.enterInitializationMode()
    fmu.setReal([vr["q_start[1]"]], [0.25])
    assert fmu.getReal([vr["q[1]"]]) == [0.25]
    fmu.exitInitializationMode()
    assert fmu.getReal([vr["q[1]"]]) == [0.25]


def test_two_instances_side_by_side(make_plant, vr):
    a, _ = make_plant("a")
    b, _ = make_plant("b")
    solo, _ = make_plant("solo")
    b.setReal([vr["gravity"]], [0.0])
    for f in (a, b, solo):
        init(f)
    zero = lambda t: [0.0, 0.0, 0.0]  # noqa: E731
    qa, qb = [], []
    t = 0.0
    for _ in range(1000):
        ra, _ = run(a, vr, 1, t, zero)
        rb, _ = run(b, vr, 1, t, zero)
        qa.append(ra[0])
        qb.append(rb[0])
        t += H
    qs, _ = run(solo, vr, 1000, 0.0, zero)
    np.testing.assert_array_equal(np.array(qa), qs)
    assert np.all(np.array(qb) == 0.0)  # no gravity, no torque: b stays
    assert np.abs(qs[-1]).max() > 1e-3  # while gravity moves a


def test_fmu_state_get_set_reproduces_a_trajectory_bit_for_bit(make_plant, vr):
    fmu, _ = make_plant()
    init(fmu)
    _, t = run(fmu, vr, 1000)
    state = fmu.getFMUstate()
    first, t_end = run(fmu, vr, 1000, t)
    fmu.setFMUstate(state)
    assert fmu.getRealStatus(fmi2LastSuccessfulTime) == t
    second, _ = run(fmu, vr, 1000, t)
    np.testing.assert_array_equal(first, second)
    # Passing an existing state to fmi2GetFMUstate overwrites it (FMI 2.0 2.1.8).
    fmu.fmi2GetFMUstate(fmu.component, byref(state))
    third, _ = run(fmu, vr, 10, t_end)
    fmu.setFMUstate(state)
    again, _ = run(fmu, vr, 10, t_end)
    np.testing.assert_array_equal(third, again)
    fmu.freeFMUstate(state)
    assert not state.value


def test_serialized_state_continues_in_another_instance(make_plant, vr):
    a, _ = make_plant("a")
    init(a)
    _, t = run(a, vr, 700)
    blob = a.serializeFMUstate(a.getFMUstate())
    expected, _ = run(a, vr, 700, t)

    b, _ = make_plant("b")
    init(b)  # b is somewhere else entirely
    b.setFMUstate(b.deSerializeFMUstate(blob))
    got, _ = run(b, vr, 700, t)
    np.testing.assert_array_equal(expected, got)


def test_corrupt_serialized_state_is_refused(make_plant, vr):
    fmu, rec = make_plant()
    init(fmu)
    blob = fmu.serializeFMUstate(fmu.getFMUstate())
    for bad in (b"garbage", blob[:-3], blob[:8] + b"\x05\x00\x00\x00{bad}" + blob[50:]):
        with pytest.raises(FMICallException):
            fmu.deSerializeFMUstate(bad)
    assert "fmi2DeSerializeFMUstate" in rec.text()


def test_reset_returns_to_start_values(make_plant, vr):
    fmu, _ = make_plant()
    init(fmu)
    first, _ = run(fmu, vr, 500)
    fmu.reset()
    with pytest.raises(FMICallException):
        fmu.getReal([vr["q[1]"]])  # back in Instantiated
    init(fmu)
    again, _ = run(fmu, vr, 500)
    np.testing.assert_array_equal(first, again)


def test_logging_categories(make_plant):
    quiet, rq = make_plant("quiet", logging_on=False)
    init(quiet)
    assert rq.messages == []
    loud, rl = make_plant("loud", logging_on=True)
    init(loud)
    cats = {m[2] for m in rl.messages}
    assert "logEvents" in cats and all(m[0] == "loud" for m in rl.messages)
    assert any("initialized" in m[3] for m in rl.messages)
    loud.setDebugLogging(False, ["logEvents"])
    n = len(rl.messages)
    loud.doStep(0.0, H)
    assert all(m[2] != "logEvents" for m in rl.messages[n:])
    with pytest.raises(FMICallException):
        loud.setDebugLogging(True, ["noSuchCategory"])
    assert "unknown log category" in rl.text()
    # Errors are always logged, even with logging off.
    with pytest.raises(FMICallException):
        quiet.doStep(1.0, H)
    assert any(m[1] == ERROR for m in rq.messages)


def test_unsupported_functions_say_so(make_plant, vr):
    fmu, rec = make_plant()
    init(fmu)
    with pytest.raises(FMICallException):
        fmu.getDirectionalDerivative([vr["q[1]"]], [vr["tau[1]"]], [1.0])
    with pytest.raises(FMICallException):
        fmu.setRealInputDerivatives([vr["tau[1]"]], [1], [0.0])
    with pytest.raises(FMICallException):
        fmu.getRealOutputDerivatives([vr["q[1]"]], [1])
    with pytest.raises(FMICallException):
        fmu.cancelStep()
    with pytest.raises(FMICallException) as e:
        fmu.getStatus(fmi2DoStepStatus)
    assert status_of(e) == DISCARD
    text = rec.text()
    for word in ("providesDirectionalDerivative", "canInterpolateInputs", "maxOutputDerivativeOrder"):
        assert word in text
    assert fmu.getBooleanStatus(fmi2Terminated) is False
    fmu.doStep(0.0, H)
    assert fmu.getRealStatus(fmi2LastSuccessfulTime) == H
