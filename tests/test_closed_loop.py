"""The closed loop orchestrated by FMPy: the plant and controller FMUs, 2 kHz, the
default record as the POI. Same master algorithm as `armc simulate` (controller
first, then plant), so the two masters must agree to the last bit."""

import json
import subprocess
import zipfile

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave

from conftest import ARMC, ROOT, fmu_file

H = 0.0005
DATA = ROOT / "models" / "heart_default.csv"
SECONDS, WARMUP = 8.0, 4.0


def load(name, tmp):
    path = fmu_file(name)
    d = tmp / name
    with zipfile.ZipFile(path) as z:
        z.extractall(d)
    md = read_model_description(str(path))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=str(d), modelIdentifier=name, instanceName=name)
    fmu.instantiate()
    return fmu, {v.name: v.valueReference for v in md.modelVariables}


@pytest.fixture(scope="module")
def record():
    return np.genfromtxt(DATA, delimiter=",", skip_header=1)


def loop(reference, record, tmp):
    plant, pv = load("phantom_plant", tmp)
    ctrl, cv = load("armc_controller", tmp)
    three = lambda vr, b: [vr[f"{b}[{i}]"] for i in (1, 2, 3)]  # noqa: E731
    p_q, p_qd, p_ee, p_tau = (three(pv, b) for b in ("q_enc", "qd", "p_ee", "tau"))
    c_poi, c_q, c_qd, c_tau = (three(cv, b) for b in ("poi", "q", "qd", "tau"))
    for f in (plant, ctrl):
        f.setupExperiment(startTime=0.0)
        f.enterInitializationMode()
    ctrl.setString([cv["reference"], cv["data_file"]], [reference, str(DATA.resolve())])
    ctrl.setReal([cv["step"]], [H])
    for f in (plant, ctrl):
        f.exitInitializationMode()
    sq, n = 0.0, 0
    for k in range(int(SECONDS / H)):
        t = k * H
        q, qd = plant.getReal(p_q), plant.getReal(p_qd)
        ctrl.setReal(c_poi, list(record[k, 1:]))
        ctrl.setReal(c_q, q)
        ctrl.setReal(c_qd, qd)
        ctrl.doStep(t, H)
        plant.setReal(p_tau, ctrl.getReal(c_tau))
        plant.doStep(t, H)
        tip = np.array(plant.getReal(p_ee))
        if t + H >= WARMUP:
            sq += float(np.sum((tip - record[k + 1, 1:]) ** 2))
            n += 1
    for f in (plant, ctrl):
        f.terminate()
        f.freeInstance()
    return (sq / n) ** 0.5


def test_fmpy_closed_loop_orders_and_matches_the_rust_master(record, tmp_path):
    refs = ["exact", "rls-correlated", "none"]
    fmpy = {r: loop(r, record, tmp_path) for r in refs}
    # The physics: the exact future at the noise floor, prediction between it and none.
    assert fmpy["exact"] < 0.15
    assert fmpy["exact"] < fmpy["rls-correlated"] < fmpy["none"], fmpy
    rust = json.loads(
        subprocess.run(
            [str(ARMC), "simulate", "--json", "--duration", str(SECONDS), "--warmup", str(WARMUP),
             "--reference", ",".join(refs)],
            check=True, capture_output=True, text=True,
        ).stdout
    )
    for r in rust["results"]:
        assert r["rms_mm"] == pytest.approx(fmpy[r["reference"]], rel=1e-12), r


def test_simulate_sets_controller_parameters_and_refuses_bad_ones():
    base = [str(ARMC), "simulate", "--json", "--duration", "5", "--reference", "rls-correlated"]
    run = lambda *extra: subprocess.run(base + list(extra), capture_output=True, text=True)  # noqa: E731
    plain = json.loads(run().stdout)["results"][0]["rms_mm"]
    weighted = json.loads(run("--param", "reliability=true").stdout)["results"][0]["rms_mm"]
    assert weighted != plain  # the parameter reached the controller
    for bad in ("nonsense=1", "lambda=7", "reliability=maybe", "oops"):
        r = run("--param", bad)
        assert r.returncode != 0 and "--param" in r.stderr, (bad, r.stderr)
