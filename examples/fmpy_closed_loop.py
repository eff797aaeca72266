"""The closed loop of armc's three FMUs in plain FMPy: the heart record plays the POI,
the controller predicts it and plans torques, the PHANToM plant moves. The same master
as `armc simulate` (each 0.5 ms: controller first, then plant), so the RMS equals
`armc simulate --duration S --reference R` to 1e-9.

    .venv/bin/python examples/fmpy_closed_loop.py --seconds 8 --reference rls-bank

Needs the bundled FMUs (`cargo run --release -- bundle`, in target/fmu).
"""

import argparse
import shutil
import tempfile
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

FMU_DIR = Path(__file__).resolve().parents[1] / "target" / "fmu"
H = 0.0005  # the loop's step, s (2 kHz)


def instantiate(name, where):
    """An FMU2Slave of target/fmu/<name>.fmu and its variables by name."""
    path = FMU_DIR / f"{name}.fmu"
    md = read_model_description(str(path))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path), unzipdir=str(where / name)),
                    modelIdentifier=name, instanceName=name)
    fmu.instantiate()
    return fmu, {v.name: v.valueReference for v in md.modelVariables}


def vector(vr, base):
    """The value references of base[1], base[2], base[3]."""
    return [vr[f"{base}[{i}]"] for i in (1, 2, 3)]


def run(seconds, reference, warmup=4.0, data=None):
    where = Path(tempfile.mkdtemp(prefix="armc-example-"))
    try:
        heart, hv = instantiate("armc_heart", where)
        ctrl, cv = instantiate("armc_controller", where)
        plant, pv = instantiate("phantom_plant", where)
        for f in (heart, ctrl, plant):
            f.setupExperiment(startTime=0.0)
            f.enterInitializationMode()
        if data:  # otherwise the heart FMU plays its bundled default record
            heart.setString([hv["data_file"]], [str(data)])
            ctrl.setString([cv["data_file"]], [str(data)])  # for the exact reference
        ctrl.setString([cv["reference"]], [reference])
        ctrl.setReal([cv["step"]], [H])
        for f in (heart, ctrl, plant):
            f.exitInitializationMode()

        sq, n = 0.0, 0
        for k in range(int(round(seconds / H))):
            t = k * H
            # Controller first: the POI now, the joint angles (encoder) and velocities.
            ctrl.setReal(vector(cv, "poi"), heart.getReal(vector(hv, "poi")))
            ctrl.setReal(vector(cv, "q"), plant.getReal(vector(pv, "q_enc")))
            ctrl.setReal(vector(cv, "qd"), plant.getReal(vector(pv, "qd")))
            ctrl.doStep(t, H)
            # Then the plant with the controller's torques, and the heart to t + H.
            plant.setReal(vector(pv, "tau"), ctrl.getReal(vector(cv, "tau")))
            plant.doStep(t, H)
            heart.doStep(t, H)
            # The error at t + H, after the approach; a dropout (NaN) is not scored.
            tip = np.array(plant.getReal(vector(pv, "p_ee")))
            poi = np.array(heart.getReal(vector(hv, "poi")))
            if t + H >= warmup and np.all(np.isfinite(poi)):
                sq += float(np.sum((tip - poi) ** 2))
                n += 1
        for f in (heart, ctrl, plant):
            f.terminate()
            f.freeInstance()
        return (sq / n) ** 0.5
    finally:
        shutil.rmtree(where, ignore_errors=True)


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=8.0)
    p.add_argument("--reference", default="rls-bank", help="a predictor, exact or none")
    p.add_argument("--data", help="a t,x,y,z record (default: the bundled one)")
    a = p.parse_args()
    print(f"{a.reference}: RMS end-effector error {run(a.seconds, a.reference, data=a.data):.9f} mm")
