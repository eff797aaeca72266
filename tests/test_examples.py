"""The examples in examples/ run as a user runs them, and say what they promise: the
FMPy loop of the three FMUs equals `armc simulate` to 1e-9, the predictor example reads
a made-up camera log, the proxy equals the local controller bit for bit."""

import importlib.util
import json
import subprocess
import sys

import pytest

from conftest import ARMC, ROOT

EXAMPLES = ROOT / "examples"


def example(name):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("reference", ["rls-bank", "exact"])
def test_the_fmpy_loop_of_three_fmus_is_armc_simulate(reference, tmp_path):
    fmpy = example("fmpy_closed_loop").run(8.0, reference)
    out = subprocess.run([str(ARMC), "simulate", "--json", "--duration", "8", "--reference",
                          reference, "--out", str(tmp_path)], cwd=ROOT, check=True,
                         capture_output=True, text=True).stdout
    rust = json.loads(out)["results"][0]["rms_mm"]
    assert fmpy == pytest.approx(rust, rel=1e-9, abs=0), (fmpy, rust)


@pytest.mark.parametrize("name, args, says", [
    ("fmpy_closed_loop", ["--seconds", "5"], "rls-bank: RMS end-effector error"),
    ("predict_your_record", [], "of holding), default rls-bank"),
    ("proxy_against_serve", ["--seconds", "0.3"], "equal the local ones bit for bit"),
])
def test_each_example_runs_from_the_command_line(name, args, says):
    r = subprocess.run([sys.executable, str(EXAMPLES / f"{name}.py"), *args], cwd=ROOT,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert says in r.stdout, r.stdout
    assert "Warning" not in r.stdout + r.stderr
