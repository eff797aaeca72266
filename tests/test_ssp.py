"""The SSP of the closed loop: it validates against the SSP 1.0 schema, matches the
copy in models/, and FMPy's own SSP master runs it."""

import json
import subprocess
import zipfile

import numpy as np
import pytest
from fmpy.ssp.ssd import read_ssd
from fmpy.ssp.simulation import simulate_ssp

from conftest import ARMC, FMU_DIR, ROOT

SSP = FMU_DIR / "armc_loop.ssp"


def test_ssd_is_valid_and_is_the_one_in_models():
    ssd = read_ssd(str(SSP))  # validates against SystemStructureDescription.xsd
    assert {e.name for e in ssd.system.elements} == {"heart", "controller", "plant"}
    assert len(ssd.system.connections) == 12
    with zipfile.ZipFile(SSP) as z:
        assert z.read("SystemStructure.ssd") == (ROOT / "models" / "armc_loop.ssd").read_bytes()


def test_fmpy_runs_the_loop_from_the_ssp(tmp_path):
    r = simulate_ssp(str(SSP), stop_time=6.0, step_size=0.0005)
    t = r["time"]
    tip = np.stack([r[f"plant.p_ee[{i}]"] for i in (1, 2, 3)], -1)
    poi = np.stack([r[f"heart.poi[{i}]"] for i in (1, 2, 3)], -1)
    e = np.sqrt(((tip - poi) ** 2).sum(-1))[t >= 4.0]
    # FMPy's SSP master exchanges values after all components stepped (Jacobi): one
    # more step (0.5 ms) of delay than armc simulate (Gauss-Seidel), so close to it but
    # not equal. Measured over 4 to 6 s, the controller's default predictor (rls-bank):
    # SSP 0.314 mm, armc simulate 0.316 mm (docs/fmus.md).
    assert np.all(np.isfinite(e))
    rust = json.loads(
        subprocess.run(
            [str(ARMC), "simulate", "--json", "--duration", "6", "--reference", "rls-bank",
             "--out", str(tmp_path)],
            check=True, capture_output=True, text=True, cwd=ROOT,
        ).stdout
    )["results"][0]["rms_mm"]
    rms = float(np.sqrt(np.mean(e**2)))
    assert rms == pytest.approx(0.314, abs=5e-4), rms
    assert rust == pytest.approx(0.316, abs=5e-4), rust
    # The one step of delay costs under 2% here (measured 0.7%, the SSP lower).
    assert abs(rms - rust) < 0.02 * rust, (rms, rust)
