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


def loop(reference, record, tmp, seconds=SECONDS, controller="armc_controller", params=None,
         warmup=WARMUP):
    plant, pv = load("phantom_plant", tmp)
    ctrl, cv = load(controller, tmp)
    three = lambda vr, b: [vr[f"{b}[{i}]"] for i in (1, 2, 3)]  # noqa: E731
    p_q, p_qd, p_ee, p_tau = (three(pv, b) for b in ("q_enc", "qd", "p_ee", "tau"))
    c_poi, c_q, c_qd, c_tau = (three(cv, b) for b in ("poi", "q", "qd", "tau"))
    for f in (plant, ctrl):
        f.setupExperiment(startTime=0.0)
        f.enterInitializationMode()
    ctrl.setString([cv["reference"], cv["data_file"]], [reference, str(DATA.resolve())])
    ctrl.setReal([cv["step"]], [H])
    for name, value in (params or {}).items():
        (ctrl.setInteger if isinstance(value, int) else ctrl.setReal)([cv[name]], [value])
    for f in (plant, ctrl):
        f.exitInitializationMode()
    sq, n = 0.0, 0
    for k in range(int(seconds / H)):
        t = k * H
        q, qd = plant.getReal(p_q), plant.getReal(p_qd)
        ctrl.setReal(c_poi, list(record[k, 1:]))
        ctrl.setReal(c_q, q)
        ctrl.setReal(c_qd, qd)
        ctrl.doStep(t, H)
        plant.setReal(p_tau, ctrl.getReal(c_tau))
        plant.doStep(t, H)
        tip = np.array(plant.getReal(p_ee))
        # Dropouts in the record are not scored (nothing to score against), as in
        # `armc simulate`.
        if t + H >= warmup and np.all(np.isfinite(record[k + 1, 1:])):
            sq += float(np.sum((tip - record[k + 1, 1:]) ** 2))
            n += 1
    for f in (plant, ctrl):
        f.terminate()
        f.freeInstance()
    return (sq / n) ** 0.5


def test_fmpy_closed_loop_orders_and_matches_the_rust_master(record, tmp_path):
    refs = ["exact", "rls-correlated", "none"]
    fmpy = {r: loop(r, record, tmp_path) for r in refs}
    # The physics: knowing the future beats predicting it beats holding the measurement.
    assert fmpy["exact"] < fmpy["rls-correlated"] < fmpy["none"], fmpy
    rust = json.loads(
        subprocess.run(
            [str(ARMC), "simulate", "--json", "--duration", str(SECONDS), "--warmup", str(WARMUP),
             "--reference", ",".join(refs), "--out", str(tmp_path)],
            check=True, capture_output=True, text=True,
        ).stdout
    )
    for r in rust["results"]:
        assert r["rms_mm"] == pytest.approx(fmpy[r["reference"]], rel=1e-12), r


def test_table_one_ordering_on_the_default_record(tmp_path):
    """Table I's ordering on the whole record (56 s after the approach), through the
    Rust master, which the test above shows equal to FMPy's to 1e-12.

    Factors, from `armc simulate --seeds 10` (mean over ten records, worst seed and
    default record in brackets): rls-correlated / exact 1.16 (1.22, 1.22), none /
    rls-correlated 2.99 (2.76, 2.76), none / exact 3.48 (3.28, 3.37). With a loop of
    about 11 Hz bandwidth the MPC needs the future: holding the measurement lags the
    0.1 s fast phases; the RLS recovers most of what the exact future gives. Issue 10
    asks the estimator within 1.25 times the exact future on this record."""
    out = subprocess.run(
        [str(ARMC), "simulate", "--json", "--reference", "exact,rls-correlated,none",
         "--out", str(tmp_path)],
        check=True, capture_output=True, text=True,
    ).stdout
    rms = {r["reference"]: r["rms_mm"] for r in json.loads(out)["results"]}
    # The exact-future row near the paper's simulated 0.283 mm (what effort is set to).
    assert 0.25 < rms["exact"] < 0.32, rms
    assert rms["rls-correlated"] < 1.25 * rms["exact"], rms
    assert rms["none"] > 2.5 * rms["rls-correlated"], rms
    assert rms["none"] > 3.0 * rms["exact"], rms
    assert (tmp_path / "table1.svg").stat().st_size > 1000
    table = (tmp_path / "table1.csv").read_text().splitlines()
    # One record: no confidence interval column (there is nothing to average).
    assert table[0] == "reference,rms_mm,max_mm" and len(table) == 4


def test_table_one_over_seeds_reports_a_confidence_interval(tmp_path):
    out = subprocess.run(
        [str(ARMC), "simulate", "--json", "--seeds", "2", "--duration", "8",
         "--reference", "exact", "--out", str(tmp_path)],
        check=True, capture_output=True, text=True,
    ).stdout
    r = json.loads(out)["results"][0]
    per = r["rms_mm_per_seed"]
    assert len(per) == 2 and per[0] != per[1]  # two different records
    assert r["rms_mm"] == pytest.approx(sum(per) / 2)
    # Student t with one degree of freedom: 12.706 * sd / sqrt(2) = 12.706 * |a - b| / 2.
    assert r["rms_mm_ci95"] == pytest.approx(12.706 * abs(per[0] - per[1]) / 2, rel=1e-9)
    assert (tmp_path / "records" / "heart_seed2.csv").exists()


def test_simulate_sets_controller_parameters_and_refuses_bad_ones(tmp_path):
    base = [str(ARMC), "simulate", "--json", "--duration", "5", "--reference", "rls-correlated",
            "--out", str(tmp_path)]
    run = lambda *extra: subprocess.run(base + list(extra), capture_output=True, text=True)  # noqa: E731
    plain = json.loads(run().stdout)["results"][0]["rms_mm"]
    weighted = json.loads(run("--param", "reliability=true").stdout)["results"][0]["rms_mm"]
    # The parameter reached the controller, and in this loop the weights hurt (the
    # guide's full-record figures: 0.445 against 0.344 mm); over 5 s 0.414 against 0.325.
    assert (plain, weighted) == pytest.approx((0.325, 0.414), abs=5e-4), (plain, weighted)
    for bad in ("nonsense=1", "memory=0", "history=11", "reliability=maybe", "oops"):
        r = run("--param", bad)
        assert r.returncode != 0 and "--param" in r.stderr, (bad, r.stderr)


def test_the_score_is_in_the_frame_the_user_set(tmp_path):
    """A record 120 mm off the workspace: with `base` at its offset the loop tracks as
    on the centred record, scored tip + base against the POI in the data frame;
    without it a warning says the record is out of reach; --center finds the offset."""
    lines = DATA.read_text().splitlines()
    shifted = tmp_path / "off.csv"
    rows = []
    for line in lines[1:]:
        t, x, y, z = line.split(",")
        rows.append(f"{t},{float(x) + 10:.5f},{float(y) - 5:.5f},{float(z) + 120:.5f}")
    shifted.write_text("\n".join([lines[0]] + rows) + "\n")

    def run(data, *extra):
        r = subprocess.run([str(ARMC), "simulate", "--json", "--data", str(data), "--duration",
                            "6", "--reference", "exact,rls-bank", "--out", str(tmp_path), *extra],
                           capture_output=True, text=True)
        rms = {x["reference"]: x for x in json.loads(r.stdout)["results"]} if r.returncode == 0 else None
        return rms, r.stderr, r.returncode

    centred, said, _ = run(DATA)
    assert "outside the PHANToM's workspace" not in said
    based, said, _ = run(shifted, "--param", "base[1]=10", "--param", "base[2]=-5",
                         "--param", "base[3]=120")
    assert "outside" not in said
    for ref in ("exact", "rls-bank"):
        assert based[ref]["rms_mm"] == pytest.approx(centred[ref]["rms_mm"], rel=1e-6)
    lost, said, _ = run(shifted)
    assert "100% of the record lies outside the PHANToM's workspace" in said, said
    assert lost["exact"]["rms_mm"] > 5 and lost["exact"]["constrained_fraction"] > 0.3
    found, said, _ = run(shifted, "--center")
    assert "--center: base = (10.4" in said, said
    for ref in ("exact", "rls-bank"):
        assert found[ref]["rms_mm"] == pytest.approx(centred[ref]["rms_mm"], rel=0.02)
    _, said, code = run(shifted, "--center", "--param", "base[1]=10")
    assert code != 0 and "--center sets base[1..3] itself" in said


def test_horizon_constraints_keep_the_arm_off_its_stops(tmp_path):
    """docs/closed-loop.md, "Near the workspace's edge": the default record 70 mm below
    the robot's origin dips past the q2 stop. With the first move alone constrained the
    arm follows it onto the stop 0.9% of the time; with mpc_constraints = horizon the
    predicted joint path is held inside the limits and the arm never touches a stop,
    at the RMS the docs state."""
    def run(mode):
        r = subprocess.run([str(ARMC), "simulate", "--json", "--duration", "20", "--reference",
                            "exact", "--param", "base[2]=70", "--param",
                            f"mpc_constraints={mode}", "--out", str(tmp_path)],
                           check=True, capture_output=True, text=True)
        return json.loads(r.stdout)["results"][0]

    first, horizon = run("first"), run("horizon")
    assert first["stop_fraction"] == pytest.approx(0.009, abs=0.0005), first
    assert first["rms_mm"] == pytest.approx(0.2733, abs=5e-5)
    assert horizon["stop_fraction"] == 0.0, horizon
    assert horizon["rms_mm"] == pytest.approx(0.2897, abs=5e-5)
    assert horizon["constrained_fraction"] == pytest.approx(0.055, abs=0.0005)
    assert horizon["fallback_fraction"] == 0.0


def test_runs_at_once_give_the_figures_of_runs_one_after_another(tmp_path):
    """`--jobs`: Table I over seeds and a sweep, its runs on two cores and on one, equal
    to the last bit (only the wall-clock figures differ)."""
    def run(jobs, *extra):
        r = subprocess.run([str(ARMC), "simulate", "--json", "--seeds", "2", "--duration", "6",
                            "--reference", "exact,rls-bank,none", "--jobs", str(jobs),
                            "--out", str(tmp_path / f"j{jobs}"), *extra],
                           check=True, capture_output=True, text=True)
        return [{k: v for k, v in x.items() if k not in ("wall_s", "realtime_factor")}
                for x in json.loads(r.stdout)["results"]]

    assert run(1) == run(2)
    sweep = []
    for jobs in (1, 2):
        out = tmp_path / f"s{jobs}"
        subprocess.run([str(ARMC), "simulate", "--duration", "6", "--reference", "exact,rls-bank",
                        "--sweep-param", "effort=1e-9,4.5e-8", "--jobs", str(jobs),
                        "--out", str(out)], check=True, capture_output=True)
        sweep.append((out / "closed_loop_effort.csv").read_text())
    assert sweep[0] == sweep[1] and len(sweep[0].splitlines()) == 3
    r = subprocess.run([str(ARMC), "simulate", "--jobs", "0"], capture_output=True, text=True)
    assert r.returncode != 0 and "--jobs 0: must be in [1, 256]" in r.stderr
