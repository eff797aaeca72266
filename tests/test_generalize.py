"""The default predictor on records it was not tuned on (issue 19): every point of the
phantom as the POI, generated records of different character (25 to 2000 Hz, noise
0.02 to 0.5 mm, 50 to 150 bpm, breathing 0 to 8 mm, arrhythmia), and records in the
formats users have (tab-separated millisecond stamps with jitter, `time_s,px,py,pz`).
Every figure here is deterministic (seeded records, on-line predictors)."""

import json
import subprocess

import numpy as np
import pytest

from conftest import ARMC, ROOT

PHANTOM = ROOT / "models" / "phantom_25hz.csv"


def armc(*args, check=True):
    return subprocess.run([str(ARMC), *map(str, args)], capture_output=True, text=True,
                          check=check)


def predict(*args):
    """`predict --json`: its cases, each with its rows by name."""
    out = json.loads(armc("predict", "--json", *args).stdout)
    return [(c, {p["predictor"]: p for p in c["predictors"]}) for c in out["cases"]], out


def test_the_default_beats_holding_on_every_point_of_the_phantom():
    """At 40 / 80 / 120 ms, every tracked point in turn as the POI: the default below
    holding everywhere, the POI at 40 ms below 0.20 mm (0.197), and within 5% of the
    best predictor there on the POI, a2 and a3 (a1: 5.5%, rls-gated 0.109 against
    0.115 mm; docs/predictors.md)."""
    cases, out = predict("--data", PHANTOM, "--poi", "all", "--lead-ms", "40,80,120",
                         "--predictor", "rls-bank,rls-gated,rls-correlated,rls-varx,krls,"
                         "rls-independent,last-value")
    assert [c["poi"] for c, _ in cases] == [None, "a1", "a2", "a3"]
    for c, by in cases:
        bank, hold = by["rls-bank"]["rms_mm"], by["last-value"]["rms_mm"]
        assert c["lead_ms"] == pytest.approx([40.0, 80.0, 120.0])
        assert all(b < 0.2 * h for b, h in zip(bank, hold)), (c["poi"], bank, hold)
        best = [min(p["rms_mm"][i] for p in by.values()) for i in range(3)]
        allowed = 1.06 if c["poi"] == "a1" else 1.05
        assert all(b <= allowed * e for b, e in zip(bank, best)), (c["poi"], bank, best)
    poi = cases[0][1]["rls-bank"]["rms_mm"]
    assert poi == pytest.approx([0.197, 0.197, 0.196], abs=5e-4)
    # The pooled row: the default's ratio to holding at each lead (0.11, 0.07, 0.06).
    pooled = {p["predictor"]: p for p in out["pooled"]}
    assert pooled["rls-bank"]["ratio_to_hold"] == pytest.approx([0.11, 0.07, 0.06], abs=0.005)


#: Generated kinds: (rate Hz, bpm, noise mm, breathing mm, arrhythmia, seed).
KINDS = [
    (25, 72, 0.1, 4.9, 0.0, 11),
    (250, 150, 0.5, 4.9, 0.0, 13),
    (2000, 50, 0.02, 8.0, 0.0, 14),
    (133.333333, 100, 0.07, 0.0, 0.2, 15),
    (60, 90, 0.3, 2.0, 0.1, 16),
]


@pytest.fixture(scope="module")
def kinds(tmp_path_factory):
    d = tmp_path_factory.mktemp("kinds")
    files = []
    for rate, bpm, noise, breathing, arrhythmia, seed in KINDS:
        f = d / f"k{seed}.csv"
        armc("generate", "--out", f, "--rate", rate, "--bpm", bpm, "--noise", noise,
             "--breathing", breathing, "--arrhythmia", arrhythmia, "--duration", 40,
             "--seed", seed)
        files.append(f)
    return files


def test_the_default_beats_holding_on_generated_records_of_every_kind(kinds):
    cases, _ = predict("--data", *kinds, "--lead-ms", "40,80,120", "--predictor",
                       "rls-bank,rls-correlated,last-value")
    assert len(cases) == len(KINDS)
    for (c, by), kind in zip(cases, KINDS):
        bank, hold = by["rls-bank"]["rms_mm"], by["last-value"]["rms_mm"]
        # Measured: at most 0.61 of holding (the 60 Hz record's 0.3 mm noise at 40 ms).
        assert all(b < 0.65 * h for b, h in zip(bank, hold)), (kind, bank, hold)
        # The paper's VAR is one of the bank's structures: the bank is never far worse.
        corr = by["rls-correlated"]["rms_mm"]
        assert all(b < 1.02 * r for b, r in zip(bank, corr)), (kind, bank, corr)
        # The factor from the record's rate: the loop's 133 Hz or the record's own.
        assert c["predictor_rate_hz"] <= 134 and c["predictor_rate_hz"] >= min(kind[0], 120)
        # The noise floor is estimated near what the generator put in (per axis).
        assert np.allclose(c["noise_sd_mm"], kind[2], rtol=0.5, atol=0.02), (kind, c)


def user_record(tmp_path):
    """The new user's 30 Hz record: 1.2 Hz beat, 0.25 Hz breathing, 0.1 mm noise."""
    f = tmp_path / "user.csv"
    armc("generate", "--out", f, "--rate", 30, "--bpm", 72, "--resp-rate", 0.25, "--noise",
         0.1, "--duration", 40, "--seed", 12)
    return np.genfromtxt(f, delimiter=",", skip_header=1)


def test_a_30_hz_camera_log_in_whole_milliseconds_as_tab_separated_time_ms(tmp_path):
    """Stamps 33, 34, 33 ms: taken at their rate by interpolation (said in the notes),
    the factor 1 from the rate, and the default beats holding at 33 / 67 / 100 ms."""
    rec = user_record(tmp_path)
    f = tmp_path / "camera.tsv"
    with open(f, "w") as out:
        out.write("time_ms\tx\ty\tz\n")
        for t, x, y, z in rec:
            out.write(f"{round(t * 1000)}\t{x:.4f}\t{y:.4f}\t{z:.4f}\n")
    stamps = np.diff([round(t * 1000) for t in rec[:, 0]])
    assert set(stamps) == {33, 34}
    [(c, by)], _ = predict("--data", f, "--lead-ms", "33,67,100")
    assert c["factor"] == 1 and c["sample_rate_hz"] == pytest.approx(30, rel=1e-3)
    assert any("interpolat" in n for n in c["notes"]), c["notes"]
    bank, hold = by["rls-bank"]["rms_mm"], by["last-value"]["rms_mm"]
    assert all(b < 0.5 * h for b, h in zip(bank, hold)), (bank, hold)
    # Every baseline is kept from losing to holding by the skill watch.
    for name, p in by.items():
        assert all(e <= 1.02 * h for e, h in zip(p["rms_mm"], hold)), (name, p, hold)
    # The text table says which predictor won and marks the default.
    text = armc("predict", "--data", f, "--lead-ms", "33,67,100").stdout
    assert "rls-bank (default)" in text and "*" in text


def test_a_time_s_px_py_pz_file(tmp_path):
    rec = user_record(tmp_path)
    f = tmp_path / "log.csv"
    with open(f, "w") as out:
        out.write("time_s,px,py,pz\n")
        for t, x, y, z in rec:
            out.write(f"{t:.6f},{x:.5f},{y:.5f},{z:.5f}\n")
    [(c, by)], _ = predict("--data", f, "--lead-ms", "33,67,100")
    assert c["notes"] == ["the POI is px, py, pz"] and c["factor"] == 1
    bank, hold = by["rls-bank"]["rms_mm"], by["last-value"]["rms_mm"]
    assert all(b < 0.5 * h for b, h in zip(bank, hold)), (bank, hold)
    # The same numbers as the file in armc's own t,x,y,z form (interchangeable formats).
    plain = tmp_path / "plain.csv"
    plain.write_text(f.read_text().replace("time_s,px,py,pz", "t,x,y,z"))
    [(_, by2)], _ = predict("--data", plain, "--lead-ms", "33,67,100")
    assert by2["rls-bank"]["rms_mm"] == bank


def test_a_slow_record_warns_when_the_factor_undersamples_the_beat(tmp_path):
    """The old default --factor 15 ran a 30 Hz record's predictors at 2 Hz in silence."""
    f = tmp_path / "user.csv"
    armc("generate", "--out", f, "--rate", 30, "--bpm", 72, "--duration", 20)
    r = armc("predict", "--data", f, "--factor", 15, "--horizon", 1)
    assert "four times the heart rate" in r.stderr, r.stderr
    assert "four times" not in armc("predict", "--data", f, "--horizon", 1).stderr
