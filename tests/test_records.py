"""Records as researchers have them (issue 10): a record at any rate with further
channels, through the heart-record FMU (its channels as outputs, past its end as
asked) and through `armc predict` and `armc simulate`."""

import json
import subprocess
import zipfile

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2LastSuccessfulTime, fmi2Terminated

from conftest import ARMC, ROOT, fmu_file

PHANTOM = ROOT / "models" / "phantom_25hz.csv"
H = 0.0005


@pytest.fixture
def heart(tmp_path):
    d = tmp_path / "heart"
    with zipfile.ZipFile(fmu_file("armc_heart")) as z:
        z.extractall(d)
    md = read_model_description(str(fmu_file("armc_heart")))
    made = []

    def make(name="heart"):
        f = FMU2Slave(guid=md.guid, unzipDirectory=str(d), modelIdentifier="armc_heart",
                      instanceName=name)
        f.instantiate()
        made.append(f)
        return f, {v.name: v.valueReference for v in md.modelVariables}

    yield make
    for f in made:
        f.freeInstance()


def start(fmu, vr, data, at_end=0):
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.setString([vr["data_file"]], [str(data)])
    fmu.setInteger([vr["at_end"]], [at_end])
    fmu.exitInitializationMode()


def test_the_heart_fmu_plays_a_25_hz_record_with_its_auxiliary_points(heart):
    rec = np.genfromtxt(PHANTOM, delimiter=",", skip_header=1)
    f, vr = heart()
    start(f, vr, PHANTOM)
    names = f.getString([vr["aux_names"]])[0].decode()
    assert names.split(",") == ["a1_x", "a1_y", "a1_z", "a2_x", "a2_y", "a2_z", "a3_x",
                                "a3_y", "a3_z"]
    aux = [vr[f"aux[{i}]"] for i in range(1, 17)]
    poi = [vr[f"poi[{i}]"] for i in (1, 2, 3)]
    t = 0.0
    for k in range(1, 801):  # 0.4 s at 2 kHz: the record's samples 0..10
        f.doStep(t, H)
        t += H
        if k % 80 == 0:  # a 25 Hz sample instant: that sample, exactly
            i = k // 80
            np.testing.assert_allclose(f.getReal(poi), rec[i, 1:4], rtol=0, atol=1e-12)
            got = f.getReal(aux)
            np.testing.assert_allclose(got[:9], rec[i, 4:], rtol=0, atol=1e-12)
            assert all(np.isnan(got[9:]))


def test_the_heart_fmus_default_experiment_is_its_bundled_records_length():
    md = read_model_description(str(fmu_file("armc_heart")))
    rec = np.genfromtxt(ROOT / "models" / "heart_default.csv", delimiter=",", skip_header=1)
    e = md.defaultExperiment  # FMPy gives the attributes as text
    assert float(e.startTime) == 0.0
    assert float(e.stopTime) == pytest.approx(rec[-1, 0] - rec[0, 0], abs=1e-9)
    assert float(e.stepSize) == pytest.approx(0.0005)


def test_past_the_end_the_record_holds_loops_or_stops(heart, tmp_path):
    short = tmp_path / "short.csv"
    t = np.arange(0, 1.0001, 0.01)
    with open(short, "w") as out:
        out.write("t,x,y,z\n")
        for v in t:
            out.write(f"{v:.2f},{np.sin(2 * np.pi * v):.6f},0,0\n")
    seen = {}
    for mode in (0, 1, 2):
        f, vr = heart(f"h{mode}")
        start(f, vr, short, at_end=mode)
        xs, now = [], 0.0
        try:
            for _ in range(3000):  # 1.5 s
                f.doStep(now, H)
                now += H
                xs.append(f.getReal([vr["poi[1]"]])[0])
        except FMICallException:
            pass
        seen[mode] = (np.array(xs), f.getBooleanStatus(fmi2Terminated))
        if mode == 2:
            # The refused step did not happen: the last successful time is the end of
            # the last step taken (1.0 s), not of the refused one (1.0005 s).
            assert f.getRealStatus(fmi2LastSuccessfulTime) == pytest.approx(1.0, abs=1e-12)
    held, _ = seen[0]
    assert len(held) == 3000 and np.all(held[2000:] == held[1999])
    looped, _ = seen[1]
    assert len(looped) == 3000 and np.max(np.abs(np.diff(looped))) < 0.01  # no jump
    assert np.std(looped[2200:]) > 0.3  # it moves again
    stopped, terminated = seen[2]
    assert terminated and len(stopped) == 2000


def test_predict_and_simulate_take_the_phantom_record(tmp_path):
    out = json.loads(subprocess.run(
        [str(ARMC), "predict", "--data", str(PHANTOM), "--factor", "1", "--horizon", "3",
         "--predictor", "rls-correlated,last-value", "--json"],
        check=True, capture_output=True, text=True).stdout)["cases"][0]
    by = {p["predictor"]: p for p in out["predictors"]}
    assert out["sample_rate_hz"] == pytest.approx(25.0)
    # The figures docs/predictors.md prints (3 decimals: the tolerance is its last digit).
    assert by["last-value"]["rms_mm"] == pytest.approx([1.188, 1.766, 2.199], abs=5e-4)
    assert by["rls-correlated"]["rms_mm"] == pytest.approx([0.253, 0.256, 0.256], abs=5e-4)
    r = subprocess.run(
        [str(ARMC), "simulate", "--data", str(PHANTOM), "--json", "--warmup", "5",
         "--reference", "exact,none", "--out", str(tmp_path)],
        check=True, capture_output=True, text=True)
    assert "25 Hz, brought to the loop's 2 kHz by Lanczos interpolation" in r.stderr
    rms = {x["reference"]: x["rms_mm"] for x in json.loads(r.stdout)["results"]}
    assert rms["exact"] < rms["none"]


def test_the_fallback_keeps_a_lost_predictor_no_worse_than_no_prediction(tmp_path):
    """NLMS forced to lose lock (its normalized step at 1, 20 times its default, so
    every update overshoots) is worse than holding the measurement (1.56 against 0.95
    mm in closed loop without the fallback): the controller sees it and follows the
    held measurement instead."""
    def run(*extra):
        out = subprocess.run(
            [str(ARMC), "simulate", "--json", "--duration", "20", "--reference", "nlms,none",
             "--param", "nlms_step=1", "--out", str(tmp_path), *extra],
            check=True, capture_output=True, text=True).stdout
        return {r["reference"]: r for r in json.loads(out)["results"]}
    on = run()
    off = run("--param", "fallback=false")
    assert off["nlms"]["rms_mm"] > 1.2 * off["none"]["rms_mm"], off
    assert on["nlms"]["rms_mm"] < 1.05 * on["none"]["rms_mm"], on
    assert on["nlms"]["fallback_fraction"] > 0.9 and on["none"]["fallback_fraction"] == 0.0


#: Every predictor kind (`predict`'s default list and krls).
ALL_PREDICTORS = ("rls-bank,rls-correlated,rls-gated,rls-varx,krls,rls-adaptive,"
                  "rls-independent,fourier-ekf,nlms,previous-cycle,last-value")


def predict_json(data, *extra):
    """`predict --json` on `data` at 40, 80, 120 ms: the one case and its rows by name."""
    out = json.loads(subprocess.run(
        [str(ARMC), "predict", "--data", str(data), "--factor", "1", "--horizon", "3",
         "--json", *extra], check=True, capture_output=True, text=True).stdout)
    [case] = out["cases"]
    return case, {p["predictor"]: p for p in case["predictors"]}


def predict_phantom(*extra):
    return predict_json(PHANTOM, *extra)


#: Every predictor on the phantom, on line, RMS mm at 40 / 80 / 120 ms, as `predict`
#: prints them (deterministic: the tolerance is the printed digit).
PHANTOM_FIGURES = {
    "rls-bank": [0.197, 0.197, 0.196],
    "rls-correlated": [0.253, 0.256, 0.256],
    "rls-gated": [0.193, 0.192, 0.191],
    "rls-varx": [0.211, 0.212, 0.211],
    "krls": [0.210, 0.203, 0.199],
    "rls-adaptive": [0.253, 0.256, 0.256],
    "rls-independent": [0.299, 0.298, 0.298],
    "fourier-ekf": [0.564, 0.631, 0.694],
    "nlms": [0.605, 0.750, 0.857],
    "previous-cycle": [0.536, 0.582, 0.638],
    "last-value": [1.188, 1.766, 2.199],
}


def test_every_predictor_beats_holding_on_the_phantom_and_the_further_points_help():
    """Issue 10: on the real record every predictor is below last-value hold at 40, 80
    and 120 ms (the Fourier/EKF and NLMS were worse than holding), each at its figure,
    and the VARX over the three auxiliary points beats the POI alone."""
    _, by = predict_phantom("--predictor", ALL_PREDICTORS)
    assert set(by) == set(PHANTOM_FIGURES)
    for name, figures in PHANTOM_FIGURES.items():
        assert by[name]["rms_mm"] == pytest.approx(figures, abs=5e-4), (name, by[name]["rms_mm"])
    hold = by.pop("last-value")["rms_mm"]
    for name, p in by.items():
        assert all(a < 0.55 * b for a, b in zip(p["rms_mm"], hold)), (name, p["rms_mm"], hold)
    assert by["rls-varx"]["rms_mm"][0] < 0.9 * by["rls-correlated"]["rms_mm"][0]
    # The target figure, on line: below 0.20 mm at 40, 80 and 120 ms, by the
    # VARX split by where in the cycle a sample is (rls-gated); the VARX alone is not.
    assert all(e < 0.20 for e in by["rls-gated"]["rms_mm"]), by["rls-gated"]["rms_mm"]
    # ... and by the default (0.197, 0.197, 0.196 mm), within 3% of rls-gated.
    assert all(e < 0.20 for e in by["rls-bank"]["rms_mm"]), by["rls-bank"]["rms_mm"]
    assert all(b < 1.03 * g for b, g in zip(by["rls-bank"]["rms_mm"], by["rls-gated"]["rms_mm"]))
    # Per axis: the stereo depth (z) carries most of the error.
    x, y, z = by["rls-correlated"]["rms_axes_mm"][0]
    assert z > 3 * max(x, y)
    e = by["rls-correlated"]
    assert e["rms_mm"][0] == pytest.approx(np.sqrt(x * x + y * y + z * z), rel=1e-9)


def test_split_freezes_after_the_fraction_and_scores_the_rest():
    out, by = predict_phantom("--split", "0.8", "--predictor", "rls-correlated,last-value")
    assert out["mode"] == "split" and out["split"] == 0.8
    # 750 samples: adapted on 600, scored on the 150 after (less the horizon).
    assert by["last-value"]["count"][0] == 149
    # The held-out hold figure: 1.186 mm (published beside the LSTM: 1.184).
    assert by["last-value"]["rms_mm"][0] == pytest.approx(1.186, abs=5e-4)
    # Frozen after 80% and scored on the rest: its own figures, not the on-line ones
    # (0.253 / 0.256 / 0.256 over the whole record).
    assert by["rls-correlated"]["rms_mm"] == pytest.approx([0.231, 0.235, 0.237], abs=5e-4)
    bad = subprocess.run([str(ARMC), "predict", "--data", str(PHANTOM), "--split", "1.5"],
                         capture_output=True, text=True)
    assert bad.returncode != 0 and "--split 1.5: must be in (0, 1)" in bad.stderr


def test_given_channels_and_another_point_as_the_poi():
    """The published spatio-temporal protocol (neighbours measured at the instant
    predicted) is estimation, not forecasting: it is better than any forecast."""
    out, by = predict_phantom("--given-channels", "--predictor", "rls-varx")
    g = out["given_channels"]
    assert g["lead_ms"] == pytest.approx(40.0) and g["count"] == 625
    assert g["rms_mm"] == pytest.approx(0.139, abs=5e-4)
    assert by["rls-varx"]["rms_mm"][0] == pytest.approx(0.211, abs=5e-4)
    a3, by3 = predict_phantom("--poi", "a3", "--predictor", "last-value,rls-bank")
    assert a3["poi"] == "a3"
    # Holding a3 (1.074 mm at 40 ms), not the POI (1.188); the default on a3 as
    # docs/predictors.md prints it.
    assert by3["last-value"]["rms_mm"] == pytest.approx([1.074, 1.656, 2.072], abs=5e-4)
    assert by3["rls-bank"]["rms_mm"] == pytest.approx([0.064, 0.065, 0.066], abs=5e-4)
    bad = subprocess.run([str(ARMC), "predict", "--data", str(PHANTOM), "--poi", "a9"],
                         capture_output=True, text=True)
    assert bad.returncode != 0 and "no channel a9_x" in bad.stderr
    plain = subprocess.run([str(ARMC), "predict", "--given-channels", "--predictor",
                            "rls-correlated"], capture_output=True, text=True)
    assert plain.returncode != 0 and "needs a record with further channels" in plain.stderr


def test_the_closed_loop_on_the_phantom_is_never_worse_than_none(tmp_path):
    """Issue 10: on the phantom at its own 25 Hz (brought to the loop's 2 kHz) no
    reference tracks worse than none, and the default predictor is within 1.15 times
    the exact future (measured 1.02: 0.240 against 0.235 mm)."""
    out = subprocess.run(
        [str(ARMC), "simulate", "--data", str(PHANTOM), "--json", "--out", str(tmp_path)],
        check=True, capture_output=True, text=True).stdout
    rms = {x["reference"]: x["rms_mm"] for x in json.loads(out)["results"]}
    assert len(rms) == 8
    for ref, v in rms.items():
        assert v <= rms["none"], (ref, rms)
    assert rms["rls-bank"] < 1.15 * rms["exact"], rms


def test_the_bank_takes_only_channels_named_as_points(tmp_path):
    """rls-bank averages the further channels only when they are points
    (`<name>_x,_y,_z`): the phantom with its columns renamed c1..c9 gets the POI's
    members alone, as does the phantom with every further point missing (the centroid's
    members cannot adapt and must not predict the origin); one point missing, the
    centroid of the other two still helps."""
    lines = PHANTOM.read_text().splitlines()
    renamed = tmp_path / "renamed.csv"
    renamed.write_text("\n".join(["t,x,y,z," + ",".join(f"c{i}" for i in range(1, 10))]
                                 + lines[1:]) + "\n")
    _, named = predict_phantom("--predictor", "rls-bank")
    _, alone = predict_json(renamed, "--predictor", "rls-bank")
    assert named["rls-bank"]["rms_mm"][0] < 0.85 * alone["rls-bank"]["rms_mm"][0]
    cols = lines[0].split(",")

    def without(prefixes, name):
        gone = [i for i, c in enumerate(cols) if c[:3] in prefixes]
        rows = [",".join("nan" if i in gone else v for i, v in enumerate(r.split(",")))
                for r in lines[1:]]
        f = tmp_path / name
        f.write_text("\n".join([lines[0]] + rows) + "\n")
        return predict_json(f, "--predictor", "rls-bank,rls-gated,rls-varx,last-value")[1]

    none = without(("a1_", "a2_", "a3_"), "none.csv")
    # Not bit for bit: the centroid's held members stay in the blend at a weight of
    # order 1e-6 (measured 2e-6 relative).
    assert none["rls-bank"]["rms_mm"] == pytest.approx(alone["rls-bank"]["rms_mm"], rel=1e-5)
    one = without(("a2_",), "absent.csv")
    assert one["rls-bank"]["rms_mm"][0] < 0.85 * alone["rls-bank"]["rms_mm"][0]
    # The VARX models over a point missing from every sample hold (they cannot adapt),
    # never predicting the origin (53 mm off before).
    for name in ("rls-gated", "rls-varx"):
        assert one[name]["rms_mm"] == pytest.approx(one["last-value"]["rms_mm"], rel=1e-12)


def test_one_default_in_every_tool(tmp_path):
    """The default predictor has one name: predict's first row and its JSON, simulate's
    and latency's default rows, the controller FMU's `reference` start value."""
    out = json.loads(subprocess.run(
        [str(ARMC), "predict", "--data", str(PHANTOM), "--json", "--horizon", "1"],
        check=True, capture_output=True, text=True).stdout)
    default = out["default"]
    assert default == "rls-bank"
    assert out["cases"][0]["predictors"][0]["predictor"] == default
    assert out["cases"][0]["predictors"][0]["default"]
    md = subprocess.run([str(ARMC), "describe", "armc_controller"], check=True,
                        capture_output=True, text=True).stdout
    declared = md[md.index('<ScalarVariable name="reference"'):]
    assert f'<String start="{default}"/>' in declared[:declared.index("</ScalarVariable>")]
    h = subprocess.run([str(ARMC), "latency", "--help"], check=True, capture_output=True,
                       text=True).stdout
    assert f"[default: {default}]" in h
    sim = json.loads(subprocess.run(
        [str(ARMC), "simulate", "--json", "--duration", "5", "--warmup", "1", "--out",
         str(tmp_path)], check=True, capture_output=True, text=True).stdout)["results"]
    assert [r["reference"] for r in sim][:2] == ["exact", default]
    wrong = subprocess.run([str(ARMC), "predict", "--data", str(PHANTOM), "--predictor",
                            "rls-surface"], capture_output=True, text=True)
    assert wrong.returncode != 0 and "rls-bank" in wrong.stderr


def test_truth_scores_against_another_record_of_the_same_times(tmp_path):
    clean = tmp_path / "clean.csv"
    subprocess.run([str(ARMC), "generate", "--config", str(ROOT / "models" / "heart_default.json"),
                    "--noise", "0", "--out", str(clean)], check=True, capture_output=True)
    def run(*extra):
        out = subprocess.run(
            [str(ARMC), "simulate", "--json", "--duration", "8", "--reference", "exact",
             "--out", str(tmp_path), *extra], check=True, capture_output=True, text=True).stdout
        return json.loads(out)["results"][0]["rms_mm"]
    noisy, against_clean = run(), run("--truth", str(clean))
    # The sensor's noise (0.07 mm per axis) is in the error against the record only.
    assert against_clean < noisy - 0.01
    short = tmp_path / "short.csv"
    short.write_text("\n".join(clean.read_text().splitlines()[:4001]) + "\n")
    bad = subprocess.run([str(ARMC), "simulate", "--truth", str(short)],
                         capture_output=True, text=True)
    assert bad.returncode != 0 and "not the same times" in bad.stderr


def test_the_further_points_reach_the_controller_in_the_loop(tmp_path):
    """The record's further channels go to the controller's aux inputs: rls-varx in the
    loop regresses on them (measured 0.264 mm with them, 0.273 without), the others
    ignore them (rls-correlated bit-identical either way)."""
    def run(*extra):
        out = subprocess.run(
            [str(ARMC), "simulate", "--data", str(PHANTOM), "--json", "--reference",
             "rls-varx,rls-correlated", "--out", str(tmp_path), *extra],
            check=True, capture_output=True, text=True).stdout
        return {x["reference"]: x["rms_mm"] for x in json.loads(out)["results"]}
    with_aux, without = run(), run("--param", "aux_channels=0")
    assert with_aux["rls-varx"] < without["rls-varx"] - 0.003, (with_aux, without)
    assert with_aux["rls-correlated"] == without["rls-correlated"]
    bad = subprocess.run([str(ARMC), "simulate", "--data", str(PHANTOM), "--reference",
                          "rls-varx", "--param", "aux_channels=17"],
                         capture_output=True, text=True)
    assert bad.returncode != 0 and "aux_channels" in bad.stderr
