"""The SSP of the closed loop: it validates against the SSP 1.0 schema, matches the
copy in models/, and FMPy's own SSP master runs it."""

import zipfile

import numpy as np
from fmpy.ssp.ssd import read_ssd
from fmpy.ssp.simulation import simulate_ssp

from conftest import FMU_DIR, ROOT

SSP = FMU_DIR / "armc_loop.ssp"


def test_ssd_is_valid_and_is_the_one_in_models():
    ssd = read_ssd(str(SSP))  # validates against SystemStructureDescription.xsd
    assert {e.name for e in ssd.system.elements} == {"heart", "controller", "plant"}
    assert len(ssd.system.connections) == 12
    with zipfile.ZipFile(SSP) as z:
        assert z.read("SystemStructure.ssd") == (ROOT / "models" / "armc_loop.ssd").read_bytes()


def test_fmpy_runs_the_loop_from_the_ssp():
    r = simulate_ssp(str(SSP), stop_time=6.0, step_size=0.0005)
    t = r["time"]
    tip = np.stack([r[f"plant.p_ee[{i}]"] for i in (1, 2, 3)], -1)
    poi = np.stack([r[f"heart.poi[{i}]"] for i in (1, 2, 3)], -1)
    e = np.sqrt(((tip - poi) ** 2).sum(-1))[t >= 4.0]
    # FMPy's SSP master exchanges values after all components stepped (Jacobi): one
    # more step of delay than armc simulate; measured 0.234 mm RMS over 4 to 6 s.
    assert np.all(np.isfinite(e))
    assert np.sqrt(np.mean(e**2)) < 0.35
