"""The plant FMU as a user meets it: validation, the model description, simulate_fmu
runs at 2 kHz, and physics checked from outside through FMI (not the Rust tests again)."""

import subprocess
import zipfile

import numpy as np
import pytest
from fmpy import simulate_fmu
from fmpy.validation import validate_fmu

from conftest import ALL_FMUS, ARMC, fmu_file

L1, L2 = 0.215, 0.170  # link lengths, m (Cavusoglu et al. 2002)


@pytest.mark.parametrize("name", ALL_FMUS)
def test_validate_reports_no_problem(name):
    assert validate_fmu(str(fmu_file(name))) == []


def test_model_description(plant_md):
    md = plant_md
    assert md.fmiVersion == "2.0"
    assert md.modelExchange is None
    cs = md.coSimulation
    assert cs.modelIdentifier == "phantom_plant"
    assert cs.canGetAndSetFMUstate and cs.canSerializeFMUstate
    assert not cs.canInterpolateInputs
    assert float(md.defaultExperiment.stepSize) == pytest.approx(0.0005)
    units = {u.name for u in md.unitDefinitions}
    for v in md.modelVariables:
        if v.unit:
            assert v.unit in units, v.name
    names = [v.name for v in md.modelVariables]
    for base in ["tau", "q", "q_enc", "qd", "p_ee", "tau_applied"]:
        for i in (1, 2, 3):
            assert f"{base}[{i}]" in names
    inputs = [v.name for v in md.modelVariables if v.causality == "input"]
    assert inputs == ["tau[1]", "tau[2]", "tau[3]"]
    outputs = [v for v in md.modelVariables if v.causality == "output"]
    assert [o.variable.name for o in md.outputs] == [o.name for o in outputs]


def test_archive_layout_and_documentation(plant_fmu, plant_md):
    with zipfile.ZipFile(plant_fmu) as z:
        names = z.namelist()
        html = z.read("documentation/index.html").decode()
    assert "binaries/linux64/phantom_plant.so" in names
    assert "modelDescription.xml" in names
    for v in plant_md.modelVariables:
        assert f"<code>{v.name}</code>" in html


def test_bundle_is_deterministic(tmp_path, plant_fmu):
    """Bundling the same build twice gives the same bytes as target/fmu."""
    for d in ("a", "b"):
        subprocess.run(
            [str(ARMC), "bundle", "--no-build", "--out", str(tmp_path / d)],
            check=True,
            capture_output=True,
        )
    a = (tmp_path / "a" / "phantom_plant.fmu").read_bytes()
    b = (tmp_path / "b" / "phantom_plant.fmu").read_bytes()
    assert a == b == plant_fmu.read_bytes()


def forward(q):
    """Tip position (mm) from joint angles, written here independently of the FMU."""
    q1, q2, q3 = q[..., 0], q[..., 1], q[..., 2]
    r = L1 * np.cos(q2) + L2 * np.sin(q3)
    return 1e3 * np.stack(
        [np.sin(q1) * r, L2 - L2 * np.cos(q3) + L1 * np.sin(q2), -L1 + np.cos(q1) * r],
        axis=-1,
    )


def columns(res, base):
    return np.stack([res[f"{base}[{i}]"] for i in (1, 2, 3)], axis=-1)


def test_simulate_60_s_at_2_khz_falls_onto_its_stops(plant_fmu):
    """No torque: gravity and the counterweights take the arm onto two hard stops."""
    res = simulate_fmu(
        str(plant_fmu), stop_time=60.0, step_size=0.0005, output_interval=0.0005
    )
    assert len(res) == 120001
    assert res["time"][-1] == pytest.approx(60.0)
    q = columns(res, "q")
    assert np.all(np.isfinite(q))
    # N2 < 0 lifts the upper arm onto q_max[2]; the coupled stop (q2 - q3 <= 65 deg)
    # pushes the lower arm over its balance point, and its counterweight takes it onto
    # q_max[3]. (Without the coupled stop it fell onto q_min[3], q2 - q3 = 1.7 rad,
    # a pose the parallelogram cannot take.)
    assert q[-1, 1] == pytest.approx(1.2, abs=0.01)
    assert q[-1, 2] == pytest.approx(1.1, abs=0.01)
    assert np.all(q[:, 1] - q[:, 2] <= np.radians(65) + 0.01)
    assert abs(q[-1, 0]) < 1e-12
    # p_ee is the forward kinematics of q at every sample.
    np.testing.assert_allclose(columns(res, "p_ee"), forward(q), atol=1e-9)


def test_encoder_output_is_quantized(plant_fmu):
    res = simulate_fmu(str(plant_fmu), stop_time=0.5, step_size=0.0005, output_interval=0.0005)
    q, qe = columns(res, "q"), columns(res, "q_enc")
    res_rad = 2 * np.pi / (4 * 1024 * np.array([13.3, 11.2, 11.2]))
    err = q - qe
    assert np.all(err >= -1e-15) and np.all(err < res_rad + 1e-15)
    counts = qe / res_rad
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)
    off = simulate_fmu(
        str(plant_fmu), stop_time=0.5, step_size=0.0005, start_values={"quantize": False}
    )
    np.testing.assert_array_equal(columns(off, "q_enc"), columns(off, "q"))


def test_without_gravity_it_stays_put(plant_fmu):
    res = simulate_fmu(
        str(plant_fmu),
        stop_time=2.0,
        step_size=0.0005,
        start_values={"gravity": 0.0, "q_start[2]": 0.3, "q_start[3]": 0.2},
    )
    q = columns(res, "q")
    np.testing.assert_array_equal(q[-1], [0.0, 0.3, 0.2])


def test_torque_input_saturates_and_moves_the_base(plant_fmu):
    """A constant 1 N m on joint 1 is cut to the 0.38 N m continuous torque."""
    signals = np.array(
        [(0.0, 1.0, 0.0, 0.0), (1.0, 1.0, 0.0, 0.0)],
        dtype=[("time", float), ("tau[1]", float), ("tau[2]", float), ("tau[3]", float)],
    )
    res = simulate_fmu(
        str(plant_fmu),
        stop_time=0.1,
        step_size=0.0005,
        input=signals,
        start_values={"gravity": 0.0},
    )
    assert res["tau_applied[1]"][-1] == pytest.approx(0.38038)
    assert res["q[1]"][-1] > 0.05
    assert abs(res["q[2]"][-1]) < 1e-3
