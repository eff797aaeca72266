"""What the commands write for a researcher to plot and publish: every figure as SVG
and PNG at the size asked, Table I's figure with the spread over seeds and the
maximum, Figure 8 named by the predictor it ran, and `simulate --trajectory`: every
step of a run, whose error column gives the printed RMS."""

import csv
import json
import math
import re
import struct
import subprocess

import pytest

from conftest import ARMC, ROOT

PHANTOM = ROOT / "models" / "phantom_25hz.csv"


def armc(*args, check=True):
    return subprocess.run([str(ARMC), *map(str, args)], capture_output=True, text=True,
                          check=check, cwd=ROOT, timeout=600)


def png_size(path):
    """Width and height from the PNG's IHDR chunk (bytes 16 to 24)."""
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    return struct.unpack(">II", head[16:24])


def svg_texts(path):
    return [t.strip() for t in re.findall(r"<text[^>]*>([^<]*)<", path.read_text())]


def test_a_figure_is_svg_and_png_at_the_size_asked_with_its_terms_defined(tmp_path):
    armc("figure", 6, "--data", PHANTOM, "--out", tmp_path, "--size", "1200x750")
    assert png_size(tmp_path / "fig6.png") == (1200, 750)
    svg = (tmp_path / "fig6.svg").read_text()
    assert 'width="1200"' in svg and 'height="750"' in svg
    texts = svg_texts(tmp_path / "fig6.svg")
    # The legend's "complexity" is defined on the figure, and the title says what it ran on.
    assert "order 2 (complexity 6)" in texts
    assert any(t.startswith("complexity: coefficients per coordinate") for t in texts), texts
    assert any("phantom_25hz.csv, 25 Hz" in t for t in texts), texts
    # The default size without --size.
    armc("figure", 6, "--data", PHANTOM, "--out", tmp_path / "d")
    assert png_size(tmp_path / "d" / "fig6.png") == (960, 600)


@pytest.mark.parametrize("size,why", [
    ("100x600", "the width must be in [320, 4000]"),
    ("960x5000", "the height must be in [320, 4000]"),
    ("960", "expected WIDTHxHEIGHT"),
    ("axb", 'the width "a" is not a whole number'),
])
def test_a_size_out_of_range_is_refused_before_anything_runs(tmp_path, size, why):
    r = armc("figure", 6, "--data", PHANTOM, "--out", tmp_path, "--size", size, check=False)
    assert r.returncode != 0 and "--size" in r.stderr and why in r.stderr, r.stderr
    assert not any(tmp_path.iterdir())


def test_table_one_figure_shows_the_spread_over_seeds_the_maximum_and_the_default(tmp_path):
    out = json.loads(armc("simulate", "--json", "--seeds", "3", "--duration", "6",
                          "--reference", "exact,rls-bank", "--out", tmp_path).stdout)
    texts = svg_texts(tmp_path / "table1.svg")
    assert "rls-bank (default)" in texts and "exact" in texts
    for r in out["results"]:
        assert f"{r['rms_mm']:.3f}" in texts, (r, texts)
        assert f"max {r['max_mm']:.2f}" in texts, (r, texts)
    # One dot per record and reference: the spread behind each bar.
    assert (tmp_path / "table1.svg").read_text().count("<circle") == 3 * 2
    assert png_size(tmp_path / "table1.png") == (960, 600)


def test_figure_8_is_drawn_for_the_predictor_asked(tmp_path):
    armc("simulate", "--reference", "exact,rls-correlated", "--figure8", "--duration", "26",
         "--out", tmp_path)
    texts = svg_texts(tmp_path / "fig8.svg")
    assert "|error|, rls-correlated" in texts, texts
    header = (tmp_path / "fig8.csv").read_text().splitlines()[0]
    assert header == "t,error_exact,error_predictor,poi_x"
    assert png_size(tmp_path / "fig8.png") == (960, 600)


def read_trajectory(path):
    with open(path) as f:
        rows = list(csv.DictReader(f))
    return rows


def test_the_trajectory_holds_every_step_and_gives_the_printed_rms(tmp_path):
    f = tmp_path / "run.csv"
    out = json.loads(armc("simulate", "--json", "--reference", "rls-bank", "--duration", "6",
                          "--trajectory", f, "--out", tmp_path).stdout)
    rows = read_trajectory(f)
    assert len(rows) == 12000  # 6 s at 2 kHz
    assert list(rows[0]) == ["t_s", "poi_x_mm", "poi_y_mm", "poi_z_mm", "tip_x_mm", "tip_y_mm",
                             "tip_z_mm", "pred_x_mm", "pred_y_mm", "pred_z_mm", "tau_1_Nm",
                             "tau_2_Nm", "tau_3_Nm", "error_mm", "scored"]
    assert float(rows[0]["t_s"]) == pytest.approx(0.0005) and float(rows[-1]["t_s"]) == 6.0
    scored = [r for r in rows if r["scored"] == "1"]
    rms = math.sqrt(sum(float(r["error_mm"]) ** 2 for r in scored) / len(scored))
    result = out["results"][0]
    assert rms == pytest.approx(result["rms_mm"], rel=1e-12)
    assert max(float(r["error_mm"]) for r in scored) == pytest.approx(result["max_mm"], rel=1e-12)
    for r in rows[::997]:
        e = math.dist([float(r[f"tip_{a}_mm"]) for a in "xyz"],
                      [float(r[f"poi_{a}_mm"]) for a in "xyz"])
        assert e == pytest.approx(float(r["error_mm"]), rel=1e-9, abs=1e-12)
    # The prediction tracks the POI (an error of a fraction of a millimetre, not the
    # heart's 10 mm), and the torques are the commands: finite, not all zero.
    late = scored[-2000:]
    pred = math.sqrt(sum(sum((float(r[f"pred_{a}_mm"]) - float(r[f"poi_{a}_mm"])) ** 2
                             for a in "xyz") for r in late) / len(late))
    assert pred < 1.0, pred
    assert any(abs(float(r["tau_1_Nm"])) > 1e-3 for r in late)


def test_several_references_write_one_trajectory_each(tmp_path):
    f = tmp_path / "run.csv"
    r = armc("simulate", "--reference", "exact,none", "--duration", "5", "--trajectory", f,
             "--out", tmp_path)
    for name in ["run_exact.csv", "run_none.csv"]:
        assert len(read_trajectory(tmp_path / name)) == 10000
        assert name in r.stderr
    assert not f.exists()


def test_a_trajectory_that_cannot_be_written_is_refused_before_the_runs(tmp_path):
    r = armc("simulate", "--duration", "5", "--trajectory", tmp_path / "no" / "run.csv",
             "--out", tmp_path / "o", check=False)
    assert r.returncode != 0 and "--trajectory" in r.stderr and "no folder" in r.stderr
    assert not (tmp_path / "o").exists()
    r = armc("simulate", "--seeds", "2", "--trajectory", tmp_path / "run.csv",
             "--out", tmp_path / "o", check=False)
    assert r.returncode != 0 and "not with --seeds" in r.stderr
    assert not (tmp_path / "o").exists()
