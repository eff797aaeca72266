"""Every option acts or is refused: each of `predict`'s predictor options against each
predictor it knows, and each predictor parameter of `simulate --param` against each
reference kind. An option that is accepted must change the figures; one that would not
is refused, naming itself."""

import json
import re
import subprocess

import pytest

from conftest import ARMC, ROOT

PHANTOM = ROOT / "models" / "phantom_25hz.csv"

#: Every predictor `predict` knows.
KINDS = ["rls-bank", "rls-correlated", "rls-independent", "rls-varx", "rls-gated",
         "rls-adaptive", "krls", "fourier-ekf", "nlms", "previous-cycle", "last-value"]

#: Each predictor option of `predict` with a value unlike its default. Left out:
#: --no-watch (given to every run, below), --beats (a file of beat marks: tests/test_predict_cli.py), and the options about
#: records and scoring, which act on every predictor alike.
#: Each on the phantom (25 Hz, so D = 1 unless --factor), except change detection, on
#: the default record, where its detector triggers (on the phantom it never does, and
#: its settings have nothing to act on).
DEFAULT = ROOT / "models" / "heart_default.csv"
PREDICT_OPTIONS = [
    (PHANTOM, ["--history", "3"]), (PHANTOM, ["--order", "12"]),
    (PHANTOM, ["--memory", "5"]), (PHANTOM, ["--lambda", "0.99"]),
    (PHANTOM, ["--delta", "1"]), (PHANTOM, ["--factor", "2"]),
    (PHANTOM, ["--aa-taps", "4"]), (PHANTOM, ["--factor", "2", "--aa-taps", "4"]),
    (PHANTOM, ["--form", "inverse-qr"]),
    (DEFAULT, ["--detect-ratio", "1.1"]), (DEFAULT, ["--detect-short", "0.5"]),
    (DEFAULT, ["--detect-long", "4"]), (DEFAULT, ["--boost-lambda", "0.95"]),
    (DEFAULT, ["--boost-s", "2"]),
]


def figures(record, *args):
    """The predictors' figures of `predict --json` (not the echoed settings), or the
    refusal. With --no-watch: a predictor the watch held all the time (worse than
    holding the last sample) would show the held figures whatever its settings."""
    r = subprocess.run([str(ARMC), "predict", "--data", str(record), "--json", "--no-watch",
                        *args],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    if r.returncode != 0:
        return None, r.stderr
    cases = json.loads(r.stdout)["cases"]
    return [[(p["rms_mm"], p["mean_mm"], p["rms_axes_mm"], p["held"])
             for p in c["predictors"]] for c in cases], r.stderr


@pytest.fixture(scope="module")
def baseline():
    """The figures without the option, per record and predictor, computed when asked."""
    cache = {}

    def get(record, kind, extra=()):
        key = (record, kind, tuple(extra))
        if key not in cache:
            cache[key] = figures(record, "--predictor", kind, *extra)[0]
        return cache[key]
    return get


@pytest.mark.parametrize("record,option", PREDICT_OPTIONS, ids=lambda o: " ".join(o)
                         if isinstance(o, list) else o.name)
def test_every_predict_option_acts_on_each_predictor_or_is_refused(record, option, baseline):
    # With --factor, --aa-taps is compared with --factor alone.
    given = option[:2] if option[0] == "--factor" and len(option) > 2 else []
    silent = []
    for kind in KINDS:
        got, err = figures(record, "--predictor", kind, *option)
        if got is None:
            assert option[-2] in err, (kind, option, err)
        elif got == baseline(record, kind, given):
            silent.append(kind)
    assert not silent, f"{option} was accepted and changed nothing for {silent}"


#: Predictor parameters of the controller with a value unlike its default, and the
#: references: every predictor of the loop, the exact future and none.
SIM_PARAMS = [("history", "0.3"), ("order", "12"), ("memory", "5"), ("delta", "1"),
              ("nlms_step", "0.2"), ("factor", "5"), ("aa_taps", "4")]
SIM_REFS = ["exact", "none", "rls-bank", "rls-correlated", "rls-independent", "rls-varx",
            "rls-gated", "rls-adaptive", "krls", "fourier-ekf", "nlms", "previous-cycle"]


def loop_rms(out, *args):
    """Table I's RMS of a 6 s loop, or None and the refusal."""
    r = subprocess.run([str(ARMC), "simulate", "--json", "--duration", "6", "--out", str(out),
                        *args], capture_output=True, text=True, cwd=ROOT, timeout=300)
    if r.returncode != 0:
        return None, r.stderr
    return json.loads(r.stdout)["results"][0]["rms_mm"], r.stderr


@pytest.fixture(scope="module")
def sim_baseline(tmp_path_factory):
    out = tmp_path_factory.mktemp("base")
    return {ref: loop_rms(out, "--reference", ref)[0] for ref in SIM_REFS}


@pytest.mark.parametrize("name,value", SIM_PARAMS, ids=lambda v: str(v))
def test_every_predictor_parameter_of_simulate_acts_on_each_reference_or_is_refused(
        name, value, tmp_path, sim_baseline):
    silent = []
    for ref in SIM_REFS:
        rms, err = loop_rms(tmp_path, "--reference", ref, "--param", f"{name}={value}")
        if rms is None:
            assert f"--param {name}" in err, (ref, err)
        elif rms == sim_baseline[ref]:
            silent.append(ref)
    assert not silent, f"--param {name}={value} was accepted and changed nothing for {silent}"


#: Each range-checked predictor setting: its `predict` option and controller parameter.
RANGED = [("--order", "order"), ("--factor", "factor"), ("--aa-taps", "aa_taps"),
          ("--history", "history"), ("--memory", "memory"), ("--delta", "delta")]


def test_ranges_agree_between_the_fmu_the_cli_and_the_docs():
    """The controller FMU's min/max, `predict --help`'s "[min, max]" and the table in
    docs/predictors.md state one range per setting: declared once (predictor::limits),
    so a widened range shows in all three or the test fails."""
    from fmpy import read_model_description

    from conftest import fmu_file
    md = read_model_description(str(fmu_file("armc_controller")))
    fmu = {v.name: (float(v.min), float(v.max)) for v in md.modelVariables
           if v.causality == "parameter" and v.min is not None}
    help_text = subprocess.run([str(ARMC), "predict", "--help"], capture_output=True,
                               text=True, cwd=ROOT, timeout=60, check=True).stdout
    # clap wraps nothing at this width: each option's help is one line.
    lines = {m.group(1): m.group(2) for m in re.finditer(r"^\s+(--[a-z-]+) <\w+>\s+(.*)$",
                                                          help_text, re.M)}
    docs = (ROOT / "docs" / "predictors.md").read_text()
    rows = {m.group(1): m.group(2) for m in re.finditer(
        r"^\| [^|]+ \| `(--[a-z-]+)` / `\w+` \| [^|]+ \| ([^|]+) \|$", docs, re.M)}
    bracket = re.compile(r"\[([-+0-9.e]+), ([-+0-9.e]+)\]")
    for option, parameter in RANGED:
        lo, hi = fmu[parameter]
        m = bracket.search(lines[option])
        assert m, f"predict --help states no range for {option}: {lines[option]}"
        assert (float(m.group(1)), float(m.group(2))) == (lo, hi), \
            f"{option}: --help says {m.group(0)}, the FMU's {parameter} [{lo}, {hi}]"
        m = bracket.search(rows[option])
        assert m, f"docs/predictors.md states no range for {option}"
        assert (float(m.group(1)), float(m.group(2))) == (lo, hi), \
            f"{option}: docs/predictors.md says {m.group(0)}, the FMU [{lo}, {hi}]"
