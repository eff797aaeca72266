"""Every measured table the README and the guide show is the output of its command,
to the last printed digit: each test runs the command, finds the table in the docs by
its heading (wherever it lives: README.md or docs/*.md; it must be there once) and
compares every row and column. The runs are deterministic (fixed records, fixed
seeds), so the tolerance is half a unit of the digit the docs print; only wall-clock
columns (sim s/wall s) are left out. A deliberate change of a figure changes the docs
in the same commit, or this fails and says which cell."""

import json
import math
import re
import subprocess

import pytest

from conftest import ARMC, ROOT

PHANTOM = ROOT / "models" / "phantom_25hz.csv"


def docs():
    """README.md and the guide's pages, each as (name, text)."""
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
    return [(p.relative_to(ROOT), p.read_text()) for p in pages]


def find_once(start):
    """The lines from the first line that starts with `start` to the end of its block
    (a blank line, a fence or a line that is not a table row), found in exactly one
    place of the docs."""
    found = []
    for name, text in docs():
        lines = text.splitlines()
        for i, line in enumerate(lines):
            if line.startswith(start):
                block = [line]
                for nxt in lines[i + 1:]:
                    if not nxt.strip() or nxt.startswith("```"):
                        break
                    block.append(nxt)
                found.append((name, block))
    assert len(found) == 1, f"{start!r} found {len(found)} times in the docs: {[n for n, _ in found]}"
    return found[0][1]


def same(doc, value, where):
    """A figure the docs print (`doc`, text) equals `value` to its last printed digit."""
    doc = doc.strip().rstrip("%")
    decimals = len(doc.split(".")[1]) if "." in doc else 0
    assert math.isfinite(value), (where, value)
    assert abs(float(doc) - value) <= 0.5 * 10.0 ** -decimals + 1e-9, (
        f"{where}: the docs say {doc}, the command gives {value:.{decimals + 2}f}")


def md_rows(block):
    """A Markdown table's body rows as lists of cells (header and rule dropped)."""
    rows = [[c.strip() for c in line.strip().strip("|").split("|")] for line in block]
    return rows[0], [r for r in rows[2:]]


def run_json(*args):
    return json.loads(subprocess.run([str(ARMC), *map(str, args)], check=True,
                                     capture_output=True, text=True).stdout)


def printed_table1(block, source):
    """Table I as `armc simulate` prints it and the docs show it: the docs' block is
    compared with the command's rows, every column but the wall-clock one."""
    out = subprocess.run([str(ARMC), "simulate", *map(str, source)], cwd=ROOT, check=True,
                         capture_output=True, text=True).stdout.splitlines()
    assert out[0] == block[0], (out[0], block[0])  # the same title: record, length, warm-up
    got = {line.split()[0]: line.split() for line in out[2:] if line.strip()}
    shown = [line.split() for line in block[2:]]
    assert [r[0] for r in shown] == list(got), "the docs' rows are the command's rows"
    for row in shown:
        for col, (doc, now) in enumerate(zip(row[1:-1], got[row[0]][1:-1]), 1):
            same(doc, float(now.rstrip("%")), f"{block[0][:40]}, {row[0]}, column {col}")


@pytest.mark.parametrize("source, title", [
    ([], "Table I. Closed loop, models/heart_default.csv"),
    (["--data", "models/phantom_25hz.csv"], "Table I. Closed loop, models/phantom_25hz.csv"),
])
def test_table_one(tmp_path, source, title):
    printed_table1(find_once(title), [*source, "--out", tmp_path])


@pytest.fixture(scope="module")
def ten_seeds(tmp_path_factory):
    """`simulate --seeds 10 --json` (about 45 s on two cores): every reference on ten records."""
    return run_json("simulate", "--json", "--seeds", "10", "--out",
                    tmp_path_factory.mktemp("seeds"))


def test_table_one_over_ten_seeds(ten_seeds):
    block = find_once("Table I. Closed loop, 10 seeded records")
    got = {r["reference"]: r for r in ten_seeds["results"]}
    shown = [line.split() for line in block[2:]]
    assert [r[0] for r in shown] == list(got), "the docs' rows are the command's rows"
    for row in shown:
        r = got[row[0]]
        now = [r["rms_mm"], r["rms_mm_ci95"], r["max_mm"], 100 * r["constrained_fraction"],
               100 * r["fallback_fraction"]]
        for col, (doc, v) in enumerate(zip(row[1:-1], now), 1):
            same(doc, v, f"ten seeds, {row[0]}, column {col}")


@pytest.fixture(scope="module")
def figures(tmp_path_factory):
    """Figures 5, 6 and 7 on the default record, as `armc figure N` writes them."""
    out = tmp_path_factory.mktemp("figures")
    for n in (5, 6, 7):
        subprocess.run([str(ARMC), "figure", str(n), "--out", str(out)], check=True,
                       capture_output=True)
    return {n: json.loads((out / f"fig{n}.json").read_text()) for n in (5, 6, 7)}


@pytest.mark.parametrize("n, header", [
    (5, "| complexity | correlated, batch |"),
    (6, "| lead (ms) | complexity 6 |"),
    (7, "| D | rate (Hz) | batch | on-line |"),
])
def test_the_papers_figures(figures, n, header):
    head, rows = md_rows(find_once(header))
    table = figures[n]
    assert len(head) == len(table["columns"]), (head, table["columns"])
    # The docs show a selection of the rows: each by its first column's value.
    key = table["columns"][0]
    for shown in rows:
        [row] = [r for r in table["rows"] if abs(r[key] - float(shown[0])) < 1e-9]
        for c, (doc, col) in enumerate(zip(shown, table["columns"])):
            same(doc, row[col], f"Figure {n}, row {shown[0]}, {head[c]}")


def sweep_csv(path):
    """A sweep's CSV: its header and rows of floats."""
    lines = path.read_text().splitlines()
    return lines[0].split(","), [[float(v) for v in line.split(",")] for line in lines[1:]]


def test_the_effort_sweep(tmp_path):
    head, rows = md_rows(find_once("| effort (s^4) | exact |"))
    refs = head[1:]
    efforts = [re.match(r"[0-9.e-]+", r[0]).group(0) for r in rows]
    subprocess.run([str(ARMC), "simulate", "--reference", ",".join(refs), "--sweep-param",
                    "effort=" + ",".join(efforts), "--out", str(tmp_path)], check=True,
                   capture_output=True)
    cols, got = sweep_csv(tmp_path / "closed_loop_effort.csv")
    assert cols == ["effort"] + [f"{r}_rms_mm" for r in refs], cols
    assert len(got) == len(rows)
    for e, row, now in zip(efforts, rows, got):
        assert now[0] == float(e)
        for ref, doc, v in zip(refs, row[1:], now[1:]):
            same(doc, v, f"effort {e}, {ref}")


def prose(text):
    """A sentence the docs must hold, whitespace-insensitive (figures in prose)."""
    flat = " ".join(t for _, t in docs())
    flat = re.sub(r"\s+", " ", flat)
    return re.sub(r"\s+", " ", text) in flat


def test_the_factor_sweep_and_its_optimum(tmp_path):
    factors = [1, 2, 4, 8, 15, 20, 30, 40]
    subprocess.run([str(ARMC), "simulate", "--reference", "rls-correlated", "--sweep-factor",
                    ",".join(map(str, factors)), "--out", str(tmp_path)], check=True,
                   capture_output=True)
    table = json.loads((tmp_path / "closed_loop_factor.json").read_text())
    rms = {int(r["factor"]): r["rms_mm"] for r in table["rows"]}
    assert sorted(rms) == factors
    said = ", ".join(f"{rms[d]:.3f} at {'D = ' if d == 1 else ''}{d}" for d in factors)
    assert prose(said), f"the docs should say: {said}"
    best = min(rms, key=rms.get)
    assert 4 <= best <= 8, rms  # the shallow optimum the docs name (D = 4 to 8)
    # "D = 1 hardly worse and the paper's 15 within 5% of it"
    assert rms[15] < 1.05 * rms[best] and rms[1] < 1.05 * rms[best], rms


#: Every predictor `predict` knows (its default list and the opt-in ones).
EVERY_PREDICTOR = ("rls-bank,rls-correlated,rls-gated,rls-varx,krls,rls-adaptive,"
                   "rls-independent,fourier-ekf,nlms,previous-cycle,last-value")


def triple(cell, values, where):
    """A docs cell "a / b / c" (40, 80, 120 ms) against three figures."""
    parts = cell.replace("*", "").split("/")
    assert len(parts) == 3, (where, cell)
    for i, (doc, v) in enumerate(zip(parts, values)):
        same(doc, v, f"{where}, lead {i + 1}")


def best_other(by):
    """The best predictor at 40 ms other than the default and hold: (name, figures)."""
    name = min((n for n in by if n not in ("rls-bank", "last-value")),
               key=lambda n: by[n]["rms_mm"][0])
    return name, by[name]["rms_mm"]


def test_the_held_out_phantom_points():
    head, rows = md_rows(find_once("| point | `rls-bank` (default) | best other (which) |"))
    out = run_json("predict", "--data", PHANTOM, "--poi", "all", "--lead-ms", "40,80,120",
                   "--predictor", EVERY_PREDICTOR, "--json")
    cases = {c["poi"] or "POI": c for c in out["cases"]}
    assert [r[0] for r in rows] == list(cases)
    for row in rows:
        c = cases[row[0]]
        by = {p["predictor"]: p for p in c["predictors"]}
        triple(row[1], by["rls-bank"]["rms_mm"], f"{row[0]} rls-bank")
        name, figs = best_other(by)
        assert f"(`{name}`)" in row[2], (row[0], name, row[2])
        triple(row[2].split("(")[0], figs, f"{row[0]} {name}")
        triple(row[3], by["rls-correlated"]["rms_mm"], f"{row[0]} rls-correlated")
        triple(row[4], by["last-value"]["rms_mm"], f"{row[0]} hold")
        same(row[5], c["floor_mm"], f"{row[0]} noise floor")
        # Bold where the default is the best at every lead.
        won = all(by["rls-bank"]["rms_mm"][i] <= figs[i] for i in range(3))
        assert row[1].startswith("**") == won, (row[0], row[1], figs)


#: The generated kinds of docs/predictors.md and tests/test_generalize.py: (rate Hz, bpm,
#: noise mm, breathing mm, arrhythmia, seed, the docs' first cell).
GENERATED = [
    (25, 72, 0.1, 4.9, 0.0, 11, "25 Hz, 72, 0.1 mm, 4.9 mm, 0"),
    (250, 150, 0.5, 4.9, 0.0, 13, "250 Hz, 150, 0.5 mm, 4.9 mm, 0"),
    (2000, 50, 0.02, 8.0, 0.0, 14, "2000 Hz, 50, 0.02 mm, 8 mm, 0"),
    (133.333333, 100, 0.07, 0.0, 0.2, 15, "133 Hz, 100, 0.07 mm, 0 mm, 0.2"),
    (60, 90, 0.3, 2.0, 0.1, 16, "60 Hz, 90, 0.3 mm, 2 mm, 0.1"),
]


def test_the_generated_kinds(tmp_path):
    head, rows = md_rows(find_once("| rate, bpm, noise, breathing, arrhythmia | `rls-bank` |"))
    files = []
    for rate, bpm, noise, breathing, arrhythmia, seed, _ in GENERATED:
        f = tmp_path / f"k{seed}.csv"
        subprocess.run([str(ARMC), "generate", "--out", str(f), "--rate", str(rate), "--bpm",
                        str(bpm), "--noise", str(noise), "--breathing", str(breathing),
                        "--arrhythmia", str(arrhythmia), "--duration", "40", "--seed",
                        str(seed)], check=True, capture_output=True)
        files.append(f)
    user = tmp_path / "user.csv"
    subprocess.run([str(ARMC), "generate", "--out", str(user), "--rate", "30", "--bpm", "72",
                    "--resp-rate", "0.25", "--noise", "0.1", "--duration", "40", "--seed",
                    "12"], check=True, capture_output=True)
    labels = [g[-1] for g in GENERATED] + ["30 Hz, 72, 0.1 mm, 4.9 mm (0.25 Hz), 0",
                                           "the default record (2 kHz, 120 bpm)"]
    out = run_json("predict", "--data", *files, user, ROOT / "models" / "heart_default.csv",
                   "--lead-ms", "40,80,120", "--predictor", EVERY_PREDICTOR, "--json")
    assert sorted(r[0] for r in rows) == sorted(labels)
    shown = {r[0]: r for r in rows}
    for label, c in zip(labels, out["cases"]):
        row = shown[label]
        by = {p["predictor"]: p for p in c["predictors"]}
        triple(row[1], by["rls-bank"]["rms_mm"], f"{label} rls-bank")
        triple(row[2], by["rls-correlated"]["rms_mm"], f"{label} rls-correlated")
        triple(row[3], by["last-value"]["rms_mm"], f"{label} hold")
        # "best other" is shown where another predictor beats the default at 40 ms.
        name, figs = best_other(by)
        if figs[0] < by["rls-bank"]["rms_mm"][0]:
            assert row[4].startswith(f"`{name}`"), (label, name, row[4])
            triple(row[4].split("`")[2], figs, f"{label} {name}")
        else:
            assert row[4] == "", (label, row[4])


def test_the_predict_table_the_guide_reads():
    """The guide's sample of `predict`'s text output is that output, line for line
    (the rows it leaves out shown as `...`)."""
    start = "models/phantom_25hz.csv: 25.0000 Hz"
    found = [t for _, t in docs() if start in t]
    assert len(found) == 1
    text = found[0]
    block = text[text.index(start):].split("```")[0].rstrip("\n").splitlines()
    out = subprocess.run([str(ARMC), "predict", "--data", "models/phantom_25hz.csv",
                          "--lead-ms", "40,80,120"], cwd=ROOT, check=True,
                         capture_output=True, text=True).stdout.splitlines()
    shown = [line for line in block if line.strip() != "..."]
    assert all(line in out for line in shown), [line for line in shown if line not in out]
    # In the command's order.
    assert [out.index(line) for line in shown] == sorted(out.index(line) for line in shown)


def rms_of(*args):
    out = run_json("simulate", "--json", *args)
    return {r["reference"]: r["rms_mm"] for r in out["results"]}


def test_reliability_weights_and_the_mpc_horizon(tmp_path):
    refs = "rls-correlated,fourier-ekf,exact"
    plain = rms_of("--reference", refs, "--out", tmp_path)
    weighted = rms_of("--reference", refs, "--param", "reliability=true", "--out", tmp_path)
    said = (f"rls-correlated {weighted['rls-correlated']:.3f} against "
            f"{plain['rls-correlated']:.3f} mm, fourier-ekf {weighted['fourier-ekf']:.3f} "
            f"against {plain['fourier-ekf']:.3f}, exact {weighted['exact']:.3f} against "
            f"{plain['exact']:.3f}")
    assert prose(said), f"the docs should say: {said}"
    subprocess.run([str(ARMC), "simulate", "--reference", "exact,rls-correlated,none",
                    "--sweep-param", "mpc_steps=10,20,40", "--out", str(tmp_path)],
                   check=True, capture_output=True)
    cols, rows = sweep_csv(tmp_path / "closed_loop_mpc_steps.csv")
    per = {c[:-len("_rms_mm")]: [r[i] for r in rows] for i, c in enumerate(cols) if i}
    said = "; ".join(f"{ref} " + ", ".join(f"{v:.3f}" for v in per[ref])
                     + (" mm" if ref == "exact" else "")
                     for ref in ("exact", "rls-correlated", "none"))
    assert prose(said), f"the docs should say: {said}"


def test_the_seeds_prose(ten_seeds):
    """The ratios the guide draws from the ten-seed run (each seed's RMS over the exact
    future's on the same record)."""
    per = {r["reference"]: r["rms_mm_per_seed"] for r in ten_seeds["results"]}

    def ratio(a):
        r = [x / y for x, y in zip(per[a], per["exact"])]
        return sum(r) / len(r), max(r)

    bank, corr = ratio("rls-bank"), ratio("rls-correlated")
    said = (f"the default estimator {sum(per['rls-bank']) / 10:.3f} mm, {bank[0]:.2f} times "
            f"the exact future ({bank[1]:.2f} at worst over the seeds), level with "
            f"`rls-correlated` ({sum(per['rls-correlated']) / 10:.3f}, {corr[0]:.2f} and "
            f"{corr[1]:.2f})")
    assert prose(said), f"the docs should say: {said}"
    assert prose(f"worst seed {max(per['exact']):.3f}")
    assert prose(f"its worst {max(per['fourier-ekf']):.3f} mm")


def test_the_gap_to_the_papers_ratio(tmp_path):
    """The table of what each change costs (docs/closed-loop.md), row by row: each
    row's command, rls-correlated and exact on the default record, and their ratio."""
    head, rows = md_rows(find_once("| change | rls-correlated | exact | ratio |"))
    clean = tmp_path / "clean.csv"
    subprocess.run([str(ARMC), "generate", "--config", str(ROOT / "models" / "heart_default.json"),
                    "--noise", "0", "--out", str(clean)], check=True, capture_output=True)
    paper = ["--param", "history=0", "--param", "order=25", "--param", "aa_taps=4",
             "--param", "memory=7.5"]
    commands = {
        "the paper's settings": paper,
        "history 0.5 s": ["--param", "aa_taps=4"],
        "and the anti-aliasing filter 2D + 1": [],
        "the same, aa 1D + 1": ["--param", "aa_taps=1"],
        "the default, scored against": ["--truth", clean],
        "the exact reference from the noise-free": ["--param", f"data_file={clean}", "--truth",
                                                    clean],
        "the whole loop on the noise-free record": ["--data", clean],
        "MPC horizon 40": ["--param", "mpc_steps=40"],
        "a stiffer loop, effort 1e-9": ["--param", "effort=1e-9"],
    }
    assert len(rows) == len(commands)
    got = {}
    for row in rows:
        [label] = [k for k in commands if row[0].startswith(k)]
        rms = got[label] = rms_of("--reference", "rls-correlated,exact", "--out", tmp_path,
                                  *map(str, commands[label]))
        if row[1]:
            same(row[1], rms["rls-correlated"], f"{label}, rls-correlated")
            same(row[3], rms["rls-correlated"] / rms["exact"], f"{label}, ratio")
        same(row[2], rms["exact"], f"{label}, exact")
    noisy = got["the default, scored against"]["exact"]
    clean_future = got["the exact reference from the noise-free"]["exact"]
    said = f"{noisy:.4f} from the noisy future, {clean_future:.4f} from the clean one"
    assert prose(said), f"the docs should say: {said}"
