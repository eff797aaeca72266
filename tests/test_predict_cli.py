"""The heart-motion and predictor commands as a user runs them: generate, predict
(--json), figure, and the errors a bad file gets."""

import json
import re
import subprocess

import pytest

from conftest import ARMC, ROOT


def armc(*args, check=True):
    return subprocess.run([str(ARMC), *map(str, args)], capture_output=True, text=True, check=check)


@pytest.fixture(scope="module")
def record(tmp_path_factory):
    out = tmp_path_factory.mktemp("heart") / "short.csv"
    armc("generate", "--out", out, "--duration", 20, "--seed", 5)
    return out


def test_default_data_set_is_what_its_settings_make(tmp_path):
    """models/heart_default.csv is reproduced bit for bit from models/heart_default.json."""
    out = tmp_path / "again.csv"
    armc("generate", "--config", ROOT / "models/heart_default.json", "--out", out)
    assert out.read_bytes() == (ROOT / "models/heart_default.csv").read_bytes()
    assert (tmp_path / "again.beats.csv").read_bytes() == (ROOT / "models/heart_default.beats.csv").read_bytes()


def test_seed_decides_the_record(tmp_path, record):
    other = tmp_path / "other.csv"
    armc("generate", "--out", other, "--duration", 20, "--seed", 6)
    assert other.read_bytes() != record.read_bytes()
    again = tmp_path / "again.csv"
    armc("generate", "--out", again, "--duration", 20, "--seed", 5)
    assert again.read_bytes() == record.read_bytes()
    lines = record.read_text().splitlines()
    assert lines[0] == "t,x,y,z" and len(lines) == 40_002


def case(r):
    """The one record-and-point case of a `predict --json` run."""
    cases = json.loads(r.stdout)["cases"]
    assert len(cases) == 1
    return cases[0]


def test_predict_json(record):
    out = json.loads(armc("predict", "--data", record, "--json", "--horizon", 5).stdout)
    assert out["default"] == "rls-bank"
    [r] = out["cases"]
    assert r["factor"] == 15 and r["mode"] == "online"
    assert r["predictor_rate_hz"] == pytest.approx(2000 / 15)
    names = [p["predictor"] for p in r["predictors"]]
    # The default first, then the paper's VARs, the VARX, the baselines; nothing else.
    assert names == [
        "rls-bank",
        "rls-correlated",
        "rls-independent",
        "rls-varx",
        "fourier-ekf",
        "previous-cycle",
        "nlms",
        "last-value",
    ]
    by = {p["predictor"]: p for p in r["predictors"]}
    assert by["rls-bank"]["default"] and not by["rls-correlated"]["default"]
    bank, rls, hold = by["rls-bank"], by["rls-correlated"], by["last-value"]
    assert rls["lead_ms"] == pytest.approx([7.5 * k for k in range(1, 6)])
    assert r["lead_ms"] == pytest.approx([7.5 * k for k in range(1, 6)])
    for b, c, h in zip(bank["rms_mm"], rls["rms_mm"], hold["rms_mm"]):
        assert c < 0.5 * h
        # The bank holds the paper's model among its members: within 10% of it here.
        assert b < 1.1 * c
    assert all(x < y for x, y in zip(rls["rms_mm"], rls["rms_mm"][1:]))
    assert all(m <= s for m, s in zip(rls["mean_mm"], rls["rms_mm"]))
    assert rls["count"][0] > 1900
    # The pooled row: one per predictor, hold's ratio to itself 1.
    pooled = {p["predictor"]: p for p in out["pooled"]}
    assert pooled["last-value"]["ratio_to_hold"] == pytest.approx([1.0] * 5)
    assert all(x < 0.5 for x in pooled["rls-bank"]["ratio_to_hold"])


def test_predict_any_rate_and_batch(tmp_path):
    """A 500 Hz record with dropouts, no decimation, batch fit."""
    f = tmp_path / "slow.csv"
    armc("generate", "--out", f, "--duration", 15, "--rate", 500, "--dropouts", 20)
    r = case(
        armc("predict", "--data", f, "--json", "--factor", 1, "--batch", "--predictor", "rls-correlated")
    )
    assert r["sample_rate_hz"] == pytest.approx(500) and r["mode"] == "batch" and r["lambda"] == 1.0
    fit = r["predictors"][0]
    assert fit["lead_ms"][0] == pytest.approx(2.0) and len(fit["lead_ms"]) == 60
    # The dropouts (20 a minute) leave 4937 of the 7500 samples scored at 2 ms.
    assert fit["count"][0] == 4937
    # The figures at 2 and 32 ms (the generator's default seed: deterministic).
    assert [fit["rms_mm"][0], fit["rms_mm"][15]] == pytest.approx([0.1392, 0.2671], abs=5e-5)
    # The batch fit (weights from the whole record) beats the on-line one at every lead.
    online = case(armc("predict", "--data", f, "--json", "--factor", 1, "--predictor",
                       "rls-correlated"))["predictors"][0]["rms_mm"]
    assert online[0] == pytest.approx(0.1416, abs=5e-5)
    assert all(b < o for b, o in zip(fit["rms_mm"], online))


@pytest.mark.parametrize(
    "text, where",
    [
        ("t,x,y,z\n0,1,2,3\n0.1,1,oops,3\n", ":3: field y"),
        ("t,x,z\n0,1,2\n", ":1:"),
        ("t,x,y,z\n0,1,2,3\n0.1,1,2,3\n0.05,1,2,3\n", ":4: field t"),
    ],
)
def test_bad_files_name_line_and_field(tmp_path, text, where):
    f = tmp_path / "bad.csv"
    f.write_text(text)
    r = armc("predict", "--data", f, check=False)
    assert r.returncode != 0
    assert "bad.csv" in r.stderr and where in r.stderr, r.stderr


def test_bad_options_are_refused(record):
    for args in (["--lambda", "1.5"], ["--factor", "0"], ["--predictor", "oracle"], ["--order", "0"]):
        r = armc("predict", "--data", record, *args, check=False)
        assert r.returncode != 0 and r.stderr, args


def test_figure_writes_table_and_plot(tmp_path, record):
    out = tmp_path / "figs"
    r = armc("figure", 6, "--data", record, "--out", out)
    assert "Figure 6" in r.stdout
    table = json.loads((out / "fig6.json").read_text())
    rows = table["rows"]
    assert len(rows) == 20
    # Error grows with lead time for every complexity.
    for col in table["columns"][1:]:
        v = [row[col] for row in rows]
        assert v[0] < v[6] < v[-1], col
    assert (out / "fig6.svg").read_text().startswith("<svg")
    assert (out / "fig6.csv").read_text().splitlines()[0] == ",".join(table["columns"])


def test_beat_marks_synchronize_the_previous_cycle(record):
    beats = record.with_suffix(".beats.csv")
    assert beats.exists()
    args = ["predict", "--data", record, "--json", "--predictor", "previous-cycle"]
    plain = case(armc(*args))["predictors"][0]["rms_mm"]
    synced = case(armc(*args, "--beats", beats))["predictors"][0]["rms_mm"]
    assert synced[-1] < plain[-1]
    bad = record.parent / "bad.beats.csv"
    bad.write_text("t,premature\n0.5,0\nx,0\n")
    r = armc(*args, "--beats", bad, check=False)
    assert r.returncode != 0 and "bad.beats.csv:3: field t" in r.stderr


def test_adapt_reports_recovery(tmp_path):
    r = armc("adapt", "--out", tmp_path)
    assert "Recovery after a 120 -> 90 bpm step" in r.stdout
    step = json.loads((tmp_path / "adapt_step.json").read_text())["rows"]
    # Rows follow the printed predictor order, which the legend line names.
    legend = re.search(r"\(predictor column: (.*?)\)", r.stdout).group(1)
    index = {name: int(i) for i, name in re.findall(r"(\d+) = ([a-z-]+)", legend)}
    plain, adaptive = step[index["rls-correlated"]], step[index["rls-adaptive"]]
    assert adaptive["recovery_s"] < plain["recovery_s"]
    assert (tmp_path / "adapt_step.svg").exists()
    # The guide shows this output (docs/paper.md): every line as printed (deterministic
    # records and predictors, so every digit).
    page = (ROOT / "docs" / "paper.md").read_text()
    start = page.index("Recovery after a 120 -> 90 bpm step")
    shown = page[start:].split("```")[0].strip().splitlines()
    printed = [line for line in r.stdout.splitlines() if line.strip()]
    at = printed.index(shown[0])
    assert printed[at:at + len(shown)] == shown, "re-run `armc adapt` and update docs/paper.md"


def test_the_inverse_qr_form_gives_the_covariance_forms_figures(record):
    """`--form inverse-qr` (the square-root RLS) is the same estimator in another
    arithmetic: the same errors to 1e-6 relative on a 20 s record, end to end."""
    args = ["predict", "--data", record, "--json", "--predictor", "rls-correlated,rls-independent"]
    plain = {p["predictor"]: p["rms_mm"] for p in case(armc(*args))["predictors"]}
    qr = {p["predictor"]: p["rms_mm"] for p in case(armc(*args, "--form", "inverse-qr"))["predictors"]}
    assert plain.keys() == qr.keys()
    for name in plain:
        assert qr[name] == pytest.approx(plain[name], rel=1e-6), name
        assert qr[name] != plain[name] or name == "last-value", "the form acted"
    bad = armc("predict", "--data", record, "--form", "cholesky", check=False)
    assert bad.returncode != 0 and "--form" in bad.stderr
