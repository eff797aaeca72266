"""What the command line promises (issue 9): nothing overwrites the default record
unasked, every option acts or is refused, the command table of docs/getting-started.md
is the CLI's own, and the small reports say what they should."""

import hashlib
import json
import re
import subprocess

import pytest

from conftest import ARMC, FMU_DIR, ROOT

COMMANDS = ["bundle", "generate", "predict", "adapt", "figure", "describe", "simulate",
            "serve", "router", "proxy", "latency", "run-fmu", "plant-sim"]


def armc(*args, check=True, cwd=None):
    return subprocess.run([str(ARMC), *map(str, args)], capture_output=True, text=True,
                          check=check, cwd=cwd)


def test_generate_never_overwrites_unless_forced(tmp_path):
    default = ROOT / "models" / "heart_default.csv"
    before = hashlib.sha256(default.read_bytes()).hexdigest()
    r = armc("generate", "--out", default, "--seed", 2, "--duration", 2, check=False)
    assert r.returncode != 0 and "not overwritten without --force" in r.stderr
    assert hashlib.sha256(default.read_bytes()).hexdigest() == before
    # Without --out it writes out/heart.csv where it runs, once.
    armc("generate", "--duration", 2, cwd=tmp_path)
    assert (tmp_path / "out" / "heart.csv").exists()
    assert armc("generate", "--duration", 2, cwd=tmp_path, check=False).returncode != 0
    armc("generate", "--duration", 3, "--force", cwd=tmp_path)
    assert len((tmp_path / "out" / "heart.csv").read_text().splitlines()) == 6002


@pytest.mark.parametrize("args, says", [
    (["adapt", "--data", "x.csv"], "unexpected argument '--data'"),
    (["adapt", "--beats", "x.csv"], "unexpected argument '--beats'"),
    (["figure", "5", "--detect-ratio", "2"], "unexpected argument '--detect-ratio'"),
    (["figure", "5", "--order", "10"], "--order: the paper's figures use its dense orders"),
    (["figure", "6", "--history", "0.5"], "--history: the paper's figures use its dense orders"),
    (["predict", "--memory", "10", "--lambda", "0.99"], "cannot be used with"),
    (["figure", "5", "--batch"], "--batch: Figure 5 shows both fits"),
    (["figure", "7", "--factor", "3"], "--factor: Figure 7 sweeps the factor"),
    (["figure", "1", "--lead-ms", "10"], "--lead-ms: Figure 1"),
    (["predict", "--predictor", "rls-correlated", "--beats", "x.csv"],
     "--beats: beat marks act on previous-cycle only"),
    (["predict", "--predictor", "nlms", "--detect-short", "2"],
     "--detect-short: change detection acts on rls-adaptive only"),
    (["predict", "--predictor", "nlms,last-value", "--memory", "5"],
     "--memory: acts on the RLS predictors that take it"),
    (["predict", "--predictor", "rls-bank", "--order", "10"],
     "--order: acts on the RLS and NLMS predictors only"),
    (["simulate", "--reference", "nlms", "--param", "memory=5"],
     "--param memory: acts on the RLS predictors that take it (not nlms, rls-bank, krls) only"),
    (["simulate", "--reference", "rls-bank,exact", "--param", "nlms_step=0.1"],
     "--param nlms_step: acts on nlms only"),
    (["simulate", "--reference", "rls-bank", "--param", "history=1"],
     "--param history: acts on the RLS predictors that take it (not nlms, rls-bank, krls) only"),
    (["simulate", "--reference", "exact,none", "--param", "fallback=false"],
     "--param fallback: acts on the predictors (not exact or none) only"),
    (["simulate", "--reference", "nlms", "--sweep-param", "delta=0.1,1"],
     "--param delta: acts on the RLS predictors"),
])
def test_an_option_that_would_not_act_is_refused(args, says):
    r = armc(*args, check=False)
    assert r.returncode != 0 and says in r.stderr, r.stderr


def help_options(cmd):
    text = armc(cmd, "--help").stdout
    return set(re.findall(r"^\s+(?:-\w, )?(--[a-z0-9-]+)", text, re.M)) - {"--help"}


def command_table_rows():
    """The options of each row of the command table in docs/getting-started.md, whose
    first cell is "`command --opt ...`"."""
    rows = {}
    for line in (ROOT / "docs" / "getting-started.md").read_text().splitlines():
        m = re.match(r"\| `([a-z-]+)( [^`]*)?` \|", line)
        if m and m.group(1) in COMMANDS:
            rows[m.group(1)] = set(re.findall(r"--[a-z0-9-]+", m.group(2) or ""))
    return rows


def test_the_command_table_is_the_cli():
    rows = command_table_rows()
    assert set(rows) == set(COMMANDS), set(COMMANDS) ^ set(rows)
    for cmd in COMMANDS:
        assert rows[cmd] == help_options(cmd), (cmd, rows[cmd] ^ help_options(cmd))


def test_describe_knows_every_project_fmu_and_any_fmu_file():
    listing = armc("describe").stdout
    for fmu in ("phantom_plant", "armc_controller", "armc_heart", "armc_controller_proxy"):
        assert fmu in listing
    xml = armc("describe", "armc_controller").stdout
    assert 'modelIdentifier="armc_controller"' in xml
    md = armc("describe", FMU_DIR / "armc_heart.fmu", "--markdown").stdout
    assert md.startswith("| name |") and "`poi[1]`" in md
    r = armc("describe", "no_such_model", check=False)
    assert r.returncode != 0 and "known: phantom_plant" in r.stderr


def test_sweep_tables_go_to_stdout_and_a_bad_param_names_its_range(tmp_path):
    r = armc("simulate", "--duration", 5, "--reference", "exact", "--sweep-param",
             "mpc_steps=10,20", "--out", tmp_path)
    assert "against mpc_steps" in r.stdout
    r = armc("simulate", "--duration", 5, "--reference", "exact", "--param", "effort=-1",
             "--out", tmp_path, check=False)
    assert r.returncode != 0 and "outside the controller's range [0, 1]" in r.stderr, r.stderr
    # The references are --reference's rows: a --param reference would relabel them.
    r = armc("simulate", "--duration", 5, "--reference", "exact,none", "--param",
             "reference=rls-gated", "--out", tmp_path, check=False)
    assert r.returncode != 0 and "--param reference=rls-gated" in r.stderr, r.stderr


def test_plant_sim_json_reports_both_runs_alike():
    out = json.loads(armc("plant-sim", "--duration", 1, "--json").stdout)
    assert set(out["fmu"]) == set(out["library"]) and "max_torque_nm" in out["library"]
    assert out["identical"] is True


def test_run_fmu_holds_each_input_for_its_step_and_names_bad_fields(tmp_path):
    """`armc run-fmu` on the plant: the torque set before step k is the one the motors
    deliver over it (tau_applied in the row of t_k + h), held between input rows; a
    bad field is refused with the file, line and field."""
    inp = tmp_path / "tau.csv"
    inp.write_text("time,tau[1],tau[2],tau[3]\n0,0.01,0.02,0.03\n0.002,-0.01,0,0.05\n")
    out = tmp_path / "out.csv"
    armc("run-fmu", "phantom_plant", "--input", inp, "--stop-time", 0.005, "--out", out)
    import csv
    rows = list(csv.DictReader(open(out)))
    assert len(rows) == 11 and float(rows[-1]["time"]) == pytest.approx(0.005)
    applied = [tuple(float(r[f"tau_applied[{i}]"]) for i in (1, 2, 3)) for r in rows[1:]]
    assert applied[:4] == [(0.01, 0.02, 0.03)] * 4 and applied[4:] == [(-0.01, 0.0, 0.05)] * 6
    inp.write_text("time,tau[1],tau[2],tau[3]\n0,0,0,0\n0.001,0,x,0\n")
    r = armc("run-fmu", "phantom_plant", "--input", inp, "--stop-time", 0.01, check=False)
    assert r.returncode != 0 and f"{inp}:3: field 3 (tau[2])" in r.stderr, r.stderr
    inp.write_text("time,q[1]\n0,0\n")
    r = armc("run-fmu", "phantom_plant", "--input", inp, "--stop-time", 0.01, check=False)
    assert r.returncode != 0 and "field 2 (q[1]): not an input" in r.stderr, r.stderr
    r = armc("run-fmu", "phantom_plant", "--step", 0, check=False)
    assert r.returncode != 0 and "--step 0: must be in (0, 1] s" in r.stderr, r.stderr


def test_run_fmu_refuses_hostile_input_and_keeps_what_was_there(tmp_path):
    """Found by a black-box tester: /dev/zero as --input read without end, CRLF and
    blank lines shifted the line numbers, a failed run destroyed --out, an FMU's reason
    was lost, and a row on the step grid (5 x 0.0003 < 0.0015) was taken a step late."""
    r = armc("run-fmu", "phantom_plant", "--input", "/dev/zero", check=False)
    assert r.returncode != 0 and "/dev/zero: not a regular file" in r.stderr, r.stderr
    crlf = tmp_path / "crlf.csv"
    crlf.write_bytes(b"time,tau[1]\r\n\r\n0,0.1\r\n0.0005,xyz\r\n")
    r = armc("run-fmu", "phantom_plant", "--input", crlf, check=False)
    assert f"{crlf}:4: field 2 (tau[1])" in r.stderr, r.stderr
    out = tmp_path / "keep.csv"
    out.write_text("keep\n")
    bad = tmp_path / "bad.csv"
    bad.write_text("time,tau[1]\n0,0\n0.001,nan\n")
    r = armc("run-fmu", "phantom_plant", "--input", bad, "--out", out, check=False)
    assert r.returncode != 0 and out.read_text() == "keep\n"
    assert "input tau[1] = NaN at t = 0.001 s: refused" in r.stderr, r.stderr
    r = armc("run-fmu", "phantom_plant", "--param", "q_start[1]=3", "--stop-time", 0.01,
             check=False)
    assert "FMU instance phantom_plant: error:" in r.stderr and "joint limits" in r.stderr, r.stderr
    grid = tmp_path / "grid.csv"
    grid.write_text("time,tau[1]\n0,0\n0.0015,0.2\n")
    import csv
    r = armc("run-fmu", "phantom_plant", "--input", grid, "--step", 0.0003, "--stop-time", 0.0021)
    rows = list(csv.DictReader(r.stdout.splitlines()))
    assert [float(x["tau_applied[1]"]) for x in rows[1:]] == [0, 0, 0, 0, 0, 0.2, 0.2]


@pytest.mark.parametrize("args", [
    # Each prints well over a pipe's 64 KiB buffer, so the write after the close fails.
    ["predict", "--data", ROOT / "models" / "phantom_25hz.csv", "--factor", 1,
     "--horizon", 500, "--predictor", "last-value,rls-independent,nlms"],
    ["run-fmu", FMU_DIR / "armc_heart.fmu", "--stop-time", 2],
])
def test_a_reader_that_stops_early_ends_the_command_quietly(args):
    # `armc predict | head -1`: the reader closes the pipe after one line; armc must
    # not report a panic (it did: "failed printing to stdout: Broken pipe").
    p = subprocess.Popen([str(ARMC), *map(str, args)], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE)
    first = p.stdout.readline()
    p.stdout.close()
    _, err = p.communicate(timeout=120)
    assert first, "the command printed nothing"
    assert p.returncode == 0, (p.returncode, err.decode())
    assert b"panicked" not in err and b"Broken pipe" not in err, err.decode()


def fake_fmu(path, xml, libs=()):
    """A .fmu with `xml` as its description and `libs` = [(name, bytes)] under
    binaries/linux64/."""
    import zipfile
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("modelDescription.xml", xml)
        for name, data in libs:
            z.writestr(f"binaries/linux64/{name}", data)
    return path


def test_hostile_inputs_to_the_cli_are_refused_not_hung_or_aborted(tmp_path):
    """A third black-box client: 5000 further columns aborted predict (109 GB asked
    for); a FIFO hung generate --config and describe; an FMU whose library lacks the
    FMI functions panicked run-fmu; a modelIdentifier with ../ loaded a library from
    outside the archive; a description unpacking to gigabytes was read whole; an unknown
    settings key was ignored."""
    import os
    import zipfile
    wide = tmp_path / "wide.csv"
    cols = [f"c{i}" for i in range(20)]
    wide.write_text("t,x,y,z," + ",".join(cols) + "\n" + "".join(
        f"{k * 0.04:.2f},1,2,3," + ",".join("0" for _ in cols) + "\n" for k in range(300)))
    r = armc("predict", "--data", wide, "--factor", 1, check=False)
    assert r.returncode == 1 and "20 further channels" in r.stderr and "at most 16" in r.stderr, r.stderr
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    r = armc("generate", "--config", fifo, "--out", tmp_path / "g.csv", check=False)
    assert r.returncode == 1 and "regular file" in r.stderr, r.stderr
    fifo_fmu = tmp_path / "x.fmu"
    os.mkfifo(fifo_fmu)
    r = armc("describe", fifo_fmu, check=False)
    assert r.returncode == 1 and "not a regular file" in r.stderr, r.stderr
    cfg = tmp_path / "c.json"
    cfg.write_text('{"seed": 2, "heart_rate_bmp": 90}')
    r = armc("generate", "--config", cfg, "--out", tmp_path / "g.csv", check=False)
    assert r.returncode == 1 and "heart_rate_bmp" in r.stderr, r.stderr
    # The controller's own description, with a library that exports no FMI function,
    # and with a modelIdentifier that walks out of the archive.
    with zipfile.ZipFile(FMU_DIR / "armc_controller.fmu") as z:
        xml = z.read("modelDescription.xml").decode()
    src = tmp_path / "dummy.c"
    src.write_text("void fmi2Dummy(void) {}\n")
    lib = tmp_path / "dummy.so"
    subprocess.run(["cc", "-shared", "-fPIC", "-o", str(lib), str(src)], check=True)
    empty = fake_fmu(tmp_path / "noexports.fmu", xml, [("armc_controller.so", lib.read_bytes())])
    r = armc("run-fmu", empty, "--stop-time", 0.002, check=False)
    assert r.returncode == 1 and "cannot be used as an FMI 2.0" in r.stderr, r.stderr
    assert "panicked" not in r.stderr and "backtrace" not in r.stderr, r.stderr
    marker = tmp_path / "EVIL.so"
    marker.write_bytes(lib.read_bytes())
    evil_id = "../" * 12 + str(tmp_path / "EVIL").lstrip("/")
    evil = fake_fmu(tmp_path / "evil.fmu",
                    xml.replace('modelIdentifier="armc_controller"', f'modelIdentifier="{evil_id}"'),
                    [("x.so", b"")])
    r = armc("run-fmu", evil, "--stop-time", 0.002, check=False)
    assert r.returncode == 1 and "is not an identifier" in r.stderr, r.stderr
    # The bridge server imports through the same checks, and makes one instance, before
    # it opens a session.
    for fmu, says in ((evil, "is not an identifier"), (empty, "cannot be used as an FMI 2.0"),
                      (fifo_fmu, "not a regular file")):
        r = armc("serve", "--fmu", fmu, "--seconds", 2, check=False)
        assert r.returncode == 1 and says in r.stderr, (fmu, r.stderr)
        assert "panicked" not in r.stderr and "backtrace" not in r.stderr, r.stderr
    bomb = tmp_path / "bomb.fmu"
    with zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("modelDescription.xml", xml[:100] + " " * (70 << 20))
    r = armc("describe", bomb, check=False)
    assert r.returncode == 1 and "at most" in r.stderr, r.stderr


def test_run_fmu_output_gets_a_plain_files_permissions(tmp_path):
    """It was written as its private scratch file (0600) and moved into place."""
    import os
    import stat
    out = tmp_path / "o.csv"
    armc("run-fmu", FMU_DIR / "armc_heart.fmu", "--stop-time", 0.01, "--out", out)
    assert stat.S_IMODE(os.stat(out).st_mode) == 0o644
    os.chmod(out, 0o600)  # an existing file keeps its own
    armc("run-fmu", FMU_DIR / "armc_heart.fmu", "--stop-time", 0.01, "--out", out)
    assert stat.S_IMODE(os.stat(out).st_mode) == 0o600


def test_a_record_of_dropouts_only_is_refused_not_scored_as_perfect(tmp_path):
    f = tmp_path / "nan.csv"
    f.write_text("t,x,y,z\n" + "".join(f"{k * 0.04:.2f},nan,nan,nan\n" for k in range(400)))
    for cmd in (["predict", "--data", f, "--factor", 1], ["simulate", "--data", f]):
        r = armc(*cmd, "--out", tmp_path, check=False) if cmd[0] == "simulate" else armc(*cmd, check=False)
        assert r.returncode == 1 and "every row is a dropout" in r.stderr, (cmd, r.stderr)


def test_proxy_checks_its_target_before_building(tmp_path):
    # A target that is not an FMU, or not a Co-Simulation one, is refused with its name
    # before cargo runs (cargo's "Compiling" / "Finished" lines would be on stderr).
    missing = tmp_path / "missing.fmu"
    not_zip = tmp_path / "not_zip.fmu"
    not_zip.write_text("no archive")
    for target in (missing, not_zip):
        r = armc("proxy", target, "--out", tmp_path / "out", check=False)
        assert r.returncode != 0 and str(target) in r.stderr, r.stderr
        assert "Compiling" not in r.stderr and "Finished" not in r.stderr, r.stderr
        assert not (tmp_path / "out").exists()


# Found by a second black-box tester of the CLI (each hung, grew without bound,
# printed a score of nothing, or accepted a value outside its range).

PHANTOM = ROOT / "models" / "phantom_25hz.csv"


def short_record(tmp_path, seconds=10.0):
    lines = (ROOT / "models" / "heart_default.csv").read_text().splitlines()
    f = tmp_path / "short.csv"
    f.write_text("\n".join(lines[: int(seconds * 2000) + 1]) + "\n")
    return f


@pytest.mark.parametrize("args, says", [
    (["predict", "--predictor", "previous-cycle", "--beats", "/dev/zero"], "not a regular file"),
    (["generate", "--dropouts", "inf", "--out", "{tmp}/g.csv"], "dropouts per minute must be in [0, 600]"),
    (["generate", "--duration", "3600", "--rate", "100000", "--out", "{tmp}/g.csv"], "512 MiB"),
    (["adapt", "--lead-ms", "1e9"], "--lead-ms 1000000000: must be in (0, 1000] ms"),
    (["figure", "5", "--lead-ms", "nan"], "--lead-ms NaN"),
    (["predict", "--boost-lambda", "1.5"], "--boost-lambda 1.5: must be in (0, 1]"),
    (["predict", "--detect-ratio", "nan"], "--detect-ratio NaN"),
    (["predict", "--memory", "0.05"], "--memory 0.05: must be in [0.1, 1000] s"),
    (["predict", "--delta", "1e-12"], "--delta 1e-12: must be in [1e-6, 1e6]"),
    (["predict", "--factor", "0"], "--factor 0: must be in [1, 1000]"),
    (["predict", "--warmup", "nan"], "--warmup NaN"),
    (["simulate", "--duration", "nan"], "--duration NaN"),
    (["simulate", "--duration", "2"], "nothing would be scored"),
    (["simulate", "--figure8", "--duration", "19"], "--figure8 shows t = 20 to 25 s"),
    (["simulate", "--seeds", "2", "--data", "x.csv"], "cannot be used with"),
    (["latency", "--delays", "201"], "must be in [0, 200]"),
    (["latency", "--loss", "1.5"], "loss 1.5 must be in [0, 1)"),
    (["serve", "--config", "/dev/zero", "--seconds", "1"], "not a regular file"),
    (["serve", "--seconds", "nan"], "--seconds NaN must be in (0, 1e7]"),
])
def test_a_range_or_file_is_checked_before_any_work(tmp_path, args, says):
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    r = subprocess.run([str(ARMC), *args], capture_output=True, text=True, timeout=60,
                       cwd=ROOT)
    assert r.returncode != 0 and says in r.stderr, r.stderr


def test_a_fifo_is_no_fmu_and_a_short_record_no_figure_1(tmp_path):
    import os
    fifo = tmp_path / "fifo.fmu"
    os.mkfifo(fifo)
    for cmd in (["plant-sim", "--fmu", fifo], ["serve", "--fmu", fifo, "--seconds", "1"]):
        r = subprocess.run([str(ARMC), *map(str, cmd)], capture_output=True, text=True,
                           timeout=60, cwd=ROOT)
        assert r.returncode != 0 and "not a regular file" in r.stderr, r.stderr
    r = armc("figure", "1", "--data", short_record(tmp_path), "--factor", 1, "--out",
             tmp_path / "f", check=False)
    assert r.returncode != 0 and "Figure 1 shows t = 20 to 22 s" in r.stderr, r.stderr


def test_a_missing_coordinate_is_a_dropout_and_nothing_scored_is_refused(tmp_path):
    rows = PHANTOM.read_text().splitlines()
    cells = rows[300].split(",")
    cells[3] = ""  # z of one sample
    rows[300] = ",".join(cells)
    f = tmp_path / "nan_z.csv"
    f.write_text("\n".join(rows) + "\n")
    r = armc("predict", "--data", f, "--factor", 1, "--horizon", 1, "--json",
             "--predictor", "rls-correlated,last-value")
    for p in json.loads(r.stdout)["cases"][0]["predictors"]:
        assert all(x == x and 0 < x < 2 for x in p["rms_mm"]), p  # finite, not NaN
    # A record of dropouts after its warm-up scores nothing: refused, not 0.000.
    mostly = tmp_path / "mostly_nan.csv"
    mostly.write_text("\n".join(rows[:90] + [r.split(",")[0] + "," * 12 for r in rows[90:]])
                      + "\n")
    r = armc("predict", "--data", mostly, "--factor", 1, "--horizon", 1, check=False)
    assert r.returncode != 0 and "nothing to score" in r.stderr, r.stderr
    r = armc("simulate", "--data", mostly, "--reference", "none", "--out", tmp_path / "s",
             check=False)
    assert r.returncode != 0 and "no step was scored" in r.stderr, r.stderr


def test_a_record_plays_from_its_first_sample_whatever_its_first_time(tmp_path):
    """The phantom from 5 s on with its times kept was followed from a constant for
    its first 5 s (rls-correlated 0.504 mm against 0.250 shifted to t = 0)."""
    rows = PHANTOM.read_text().splitlines()
    head, body = rows[0], rows[1 + 125:]
    kept = tmp_path / "from5.csv"
    kept.write_text("\n".join([head] + body) + "\n")
    shifted = tmp_path / "from0.csv"
    out = []
    for r in body:
        c = r.split(",")
        c[0] = f"{float(c[0]) - 5.0:.6f}"
        out.append(",".join(c))
    shifted.write_text("\n".join([head] + out) + "\n")
    res = []
    for f in (kept, shifted):
        r = armc("simulate", "--data", f, "--duration", 6, "--warmup", 1, "--json",
                 "--reference", "exact,none", "--out", tmp_path / f.stem)
        res.append({x["reference"]: x["rms_mm"] for x in json.loads(r.stdout)["results"]})
    assert res[0] == pytest.approx(res[1], rel=1e-9), res
    assert res[0]["exact"] < res[0]["none"]
