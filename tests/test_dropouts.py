"""A record with sensor dropouts (NaN samples) runs through every master, `armc
simulate` (Rust), the FMPy loop and FMPy's SSP master, and tracks at the figures
docs/closed-loop.md gives, a little worse than the same record without them."""

import json
import subprocess
import types

import numpy as np
import pytest
import fmpy.ssp.simulation as ssp_sim
from fmpy.ssp.simulation import simulate_ssp

from conftest import ARMC, FMU_DIR, ROOT
from test_closed_loop import loop

DATA = ROOT / "models" / "heart_default.csv"
SECONDS = 20.0


@pytest.fixture(scope="module")
def dropout_record(tmp_path_factory):
    """The default record with dropouts: 12 a minute, 50 ms mean (exponential), the
    samples otherwise unchanged (same text); seed 8 puts some in every window tested
    (0.32 s missing in the first 20 s, 0.16 s within 4 to 6 s)."""
    rng = np.random.default_rng(8)
    lines = DATA.read_text().splitlines()
    n = len(lines) - 1
    dropped = np.zeros(n, bool)
    t = 0.0
    while True:
        t += rng.exponential(5.0)
        if t >= n / 2000.0:
            break
        a = int(t * 2000)
        dropped[a : a + max(1, int(rng.exponential(0.05) * 2000))] = True
    out = [lines[0]]
    for k, line in enumerate(lines[1:]):
        out.append(line.split(",")[0] + ",nan,nan,nan" if dropped[k] else line)
    path = tmp_path_factory.mktemp("dropouts") / "heart_dropouts.csv"
    path.write_text("\n".join(out) + "\n")
    assert 100 <= dropped[: int(SECONDS * 2000)].sum() <= 2000  # 0.05 to 1 s missing
    assert dropped[8000:12000].sum() > 100  # and inside the SSP's 4 to 6 s
    return path


def simulate(data, refs, tmp_path):
    out = subprocess.run(
        [str(ARMC), "simulate", "--json", "--data", str(data), "--duration", str(SECONDS),
         "--reference", ",".join(refs), "--out", str(tmp_path)],
        check=True, capture_output=True, text=True).stdout
    return {r["reference"]: r["rms_mm"] for r in json.loads(out)["results"]}


#: (clean, with dropouts) RMS mm over 20 s, as docs/closed-loop.md gives them; the
#: runs are deterministic, the tolerance the printed digit.
FIGURES = {"exact": (0.280, 0.283), "rls-correlated": (0.332, 0.371), "none": (0.945, 0.954)}


def test_simulate_runs_a_record_with_dropouts(dropout_record, tmp_path):
    refs = list(FIGURES)
    clean = simulate(DATA, refs, tmp_path / "clean")
    drop = simulate(dropout_record, refs, tmp_path / "drop")
    for r in refs:
        assert (clean[r], drop[r]) == pytest.approx(FIGURES[r], abs=5e-4), (r, clean[r], drop[r])
    # What the dropouts cost: 1.12x with the predictor, about 1% without one.
    assert drop["rls-correlated"] < 1.15 * clean["rls-correlated"]
    assert drop["exact"] < 1.02 * clean["exact"] and drop["none"] < 1.02 * clean["none"]


def test_early_on_a_gap_costs_more(dropout_record, tmp_path):
    """Over the first 8 s, while the predictor converges: 0.457 against 0.315 mm with
    the defaults, 0.460 against 0.419 with the paper's settings (docs/closed-loop.md)."""
    paper = ["--param", "history=0", "--param", "order=25", "--param", "aa_taps=4",
             "--param", "memory=7.5"]
    for extra, figures in (([], (0.315, 0.457)), (paper, (0.419, 0.460))):
        got = []
        for data in (DATA, dropout_record):
            out = subprocess.run(
                [str(ARMC), "simulate", "--json", "--data", str(data), "--duration", "8",
                 "--reference", "rls-correlated", "--out", str(tmp_path), *extra],
                check=True, capture_output=True, text=True).stdout
            got.append(json.loads(out)["results"][0]["rms_mm"])
        assert tuple(got) == pytest.approx(figures, abs=5e-4), (extra, got)


def test_the_fmpy_loop_takes_the_dropouts_and_equals_the_rust_master(dropout_record,
                                                                      tmp_path):
    rec = np.genfromtxt(dropout_record, delimiter=",", skip_header=1)
    clean = np.genfromtxt(DATA, delimiter=",", skip_header=1)
    # The window of the Rust master's test: in the first seconds the predictor is
    # still converging and one 0.16 s gap at 4 to 6 s costs more (docs/closed-loop.md, Dropouts).
    seconds = SECONDS
    fmpy = loop("rls-correlated", rec, tmp_path, seconds=seconds)
    # The Rust master's figures (the FMPy loop is the same master).
    assert (loop("rls-correlated", clean, tmp_path, seconds=seconds), fmpy) == pytest.approx(
        FIGURES["rls-correlated"], abs=5e-4)
    out = subprocess.run(
        [str(ARMC), "simulate", "--json", "--data", str(dropout_record), "--duration",
         str(seconds), "--reference", "rls-correlated", "--out", str(tmp_path)],
        check=True, capture_output=True, text=True).stdout
    rust = json.loads(out)["results"][0]["rms_mm"]
    assert rust == pytest.approx(fmpy, rel=1e-12)


def test_the_ssp_plays_the_dropout_record(dropout_record, monkeypatch):
    # FMPy's SSP master sets only numeric parameters; give it the String one, the
    # heart FMU's data_file.
    plain = ssp_sim.set_value

    def set_value(component, name, value):
        v = component.variables[name]
        if v.type == "String":
            component.fmu.setString([v.valueReference], [str(value)])
        else:
            plain(component, name, value)

    monkeypatch.setattr(ssp_sim, "set_value", set_value)
    params = types.SimpleNamespace(parameters=[
        types.SimpleNamespace(name="heart.data_file", value=str(dropout_record))])

    def rms(**kw):
        r = simulate_ssp(str(FMU_DIR / "armc_loop.ssp"), stop_time=SECONDS, step_size=0.0005,
                         **kw)
        tip = np.stack([r[f"plant.p_ee[{i}]"] for i in (1, 2, 3)], -1)
        poi = np.stack([r[f"heart.poi[{i}]"] for i in (1, 2, 3)], -1)
        keep = (r["time"] >= 4.0) & np.all(np.isfinite(poi), -1)
        e = np.sqrt(((tip - poi) ** 2).sum(-1))[keep]
        assert np.all(np.isfinite(tip))
        return float(np.sqrt(np.mean(e**2))), int((~np.all(np.isfinite(poi), -1)).sum())

    drop, missing = rms(parameter_set=params)
    clean, none = rms()
    assert missing == 653 and none == 0  # 0.33 s of the 20 s missing
    # The SSP's controller runs its default predictor (rls-bank): 0.349 against 0.331 mm.
    assert (clean, drop) == pytest.approx((0.331, 0.349), abs=5e-4), (clean, drop)


def test_generate_with_dropouts_then_simulate(tmp_path):
    for name, extra in (("clean.csv", []), ("drop.csv", ["--dropouts", "6"])):
        subprocess.run([str(ARMC), "generate", "--out", str(tmp_path / name), "--seed", "2",
                        "--duration", "12", *extra], check=True, capture_output=True)
    text = (tmp_path / "drop.csv").read_text()
    assert "nan" in text
    a = simulate(tmp_path / "clean.csv", ["rls-correlated"], tmp_path / "a")
    b = simulate(tmp_path / "drop.csv", ["rls-correlated"], tmp_path / "b")
    # 0.333 against 0.337 mm: six dropouts a minute cost about 1%.
    assert (a["rls-correlated"], b["rls-correlated"]) == pytest.approx((0.333, 0.337), abs=5e-4)
