"""A serialized FMU state re-signed after a change, as a misuse harness makes it: the
checksum guards against damage, not against a caller who recomputes it. Each change
must be refused by fmi2DeSerializeFMUstate with a logged reason, or the instance must
keep working (step, reset, start again) without a panic. Each FMU runs in a child
process, so an abort (an allocation failure cannot be caught) fails the test instead
of the suite. The changes are made to the bytes, knowing nothing of the model: every
8-byte window that reads as a plausible float (sampled), the call-state byte to every
value, seeded single-bit flips and bytes set to 0x00 and 0xff.

Run against another bundle with ARMC_FMU_DIR=... (a bundle of an older main fails)."""

import json
import subprocess
import sys

import pytest

from conftest import ROOT, fmu_file
from test_fmi_promises import make, unzipped  # noqa: F401 (fixtures)

RUNNER = r"""
import json, math, random, struct, sys, zlib, zipfile, tempfile, pathlib
sys.path.insert(0, sys.argv[3])
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
from conftest import InstanceLog

path, model, _, progress = sys.argv[1:5]
H = 0.0005 if model != "armc_heart" else 0.01
STEPS = {"phantom_plant": 1000, "armc_controller": 1000, "armc_heart": 2990}[model]
d = pathlib.Path(tempfile.mkdtemp())
zipfile.ZipFile(path).extractall(d)
md = read_model_description(path)
var = {v.name: v.valueReference for v in md.modelVariables}
data = str(pathlib.Path(sys.argv[3]).parent / "models" / "phantom_25hz.csv")

def inputs(fmu, k):
    t = k * H
    s, c = math.sin(2 * math.pi * 1.5 * t), math.cos(2 * math.pi * 1.5 * t)
    if model == "phantom_plant":
        fmu.setReal([var[f"tau[{i}]"] for i in (1, 2, 3)], [0.05 * s, 0.1 + 0.05 * s, 0.02])
    elif model == "armc_controller":
        fmu.setReal([var[f"poi[{i}]"] for i in (1, 2, 3)], [s, c, 0.5 * s])

def start(fmu):
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    if model == "armc_heart":
        fmu.setString([var["data_file"]], [data])
        fmu.setInteger([var["at_end"]], [1])
    fmu.exitInitializationMode()

def steps(fmu, n, t):
    for k in range(n):
        inputs(fmu, k)
        fmu.doStep(t, H)
        t += H
    return t

rec = InstanceLog("tamper")
fmu = FMU2Slave(guid=md.guid, unzipDirectory=str(d), modelIdentifier=model, instanceName="tamper")
fmu.instantiate(callbacks=rec.callbacks)
start(fmu)
t_state = steps(fmu, STEPS, 0.0)
good_state = fmu.getFMUstate()
blob = bytes(fmu.serializeFMUstate(good_state))
n_guid = struct.unpack_from("<I", blob, 12)[0]
head, body = blob[:16 + n_guid], blob[16 + n_guid:-4]

def seal(b):
    rec_ = head[:8] + struct.pack("<I", len(head) + len(b) + 4) + head[12:] + b
    return rec_ + struct.pack("<I", zlib.crc32(rec_))

changes = []
# Floats: every window that reads as one, long runs of them (arrays) sampled.
plausible = [i for i in range(len(body) - 7)
             if 1e-9 <= abs(struct.unpack_from("<d", body, i)[0]) <= 1e9]
runs, i = [], 0
ps = set(plausible)
for p in plausible:
    if p - 8 in ps:
        continue
    n = 1
    while p + 8 * n in ps:
        n += 1
    runs.append((p, n))
rng = random.Random(11)
singles = [p for p, n in runs if n == 1]
arrays = [p for p, n in runs if n > 1]
picked = rng.sample(singles, min(len(singles), 400))
for p, n in runs:
    if n > 1:
        picked += sorted({p, p + 8 * (n // 2), p + 8 * (n - 1)})
for p in sorted(picked):
    x = struct.unpack_from("<d", body, p)[0]
    for y in (1e-300, 1e300, float("nan"), -x):
        changes.append((f"float at {p} ({x:.6g}) = {y:g}",
                        body[:p] + struct.pack("<d", y) + body[p + 8:]))
# Every copy of the step size, to 1.16e-13 (one bit, 57, of 0.0005).
step = struct.pack("<d", H)
at = body.find(step)
while at >= 0:
    changes.append((f"step copy at {at} = 1.16e-13",
                    body[:at] + struct.pack("<d", 1.16e-13) + body[at + 8:]))
    at = body.find(step, at + 1)
# The call state: the byte before the time and start time of the snapshot's trailer.
trailer = struct.pack("<dd", t_state, 0.0)
k = body.rfind(trailer)
assert k > 0, "no time in the state's trailer"
for v in range(256):
    if v != body[k - 1]:
        changes.append((f"call state byte = {v}", body[:k - 1] + bytes([v]) + body[k:]))
# Seeded single-bit flips and bytes set to the extremes (fewer for the heart: a flip
# of its rate is a legal rate up to 100 kHz, and resampling the record there takes s).
for _ in range(400 if model == "armc_heart" else 1500):
    bit = rng.randrange(8 * len(body))
    b = bytearray(body)
    b[bit // 8] ^= 1 << (bit % 8)
    changes.append((f"bit {bit} flipped", bytes(b)))
for _ in range(300):
    p = rng.randrange(len(body))
    for v in (0x00, 0xFF):
        changes.append((f"byte {p} = {v:#x}", body[:p] + bytes([v]) + body[p + 1:]))

refused = accepted = 0
failures = []
for what, b in changes:
    with open(progress, "w") as f:
        f.write(what)
    mark = len(rec.messages)
    try:
        s = fmu.deSerializeFMUstate(seal(b))
    except FMICallException:
        refused += 1
        if not rec.messages[mark:]:
            failures.append(f"{what}: refused without a logged reason")
        continue
    accepted += 1
    try:
        fmu.setFMUstate(s)
        t = t_state
        try:
            steps(fmu, 20, t)
        except FMICallException:
            pass  # an error is a fine answer
        fmu.reset()
        start(fmu)
        steps(fmu, 1, 0.0)
    except FMICallException as e:
        failures.append(f"{what}: accepted, then the instance stopped working ({e})")
    try:
        fmu.freeFMUstate(s)
    except FMICallException:
        failures.append(f"{what}: accepted, then the state could not be freed")
    if any("panic" in m[3] for m in rec.messages[mark:]):
        failures.append(f"{what}: a panic")
    # The next change starts from the real state again.
    try:
        fmu.setFMUstate(good_state)
    except FMICallException:
        # Only a new instance is left (what a broken call state leaves an importer).
        fmu.freeInstance()
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=str(d), modelIdentifier=model,
                        instanceName="tamper")
        fmu.instantiate(callbacks=rec.callbacks)
        start(fmu)
        steps(fmu, STEPS, 0.0)
        good_state = fmu.getFMUstate()
print(json.dumps({"tried": len(changes), "refused": refused, "accepted": accepted,
                  "failures": failures}))
"""


@pytest.mark.parametrize("model", ["phantom_plant", "armc_controller", "armc_heart"])
def test_a_re_signed_state_is_refused_or_the_instance_keeps_working(tmp_path, model):
    script = tmp_path / "tamper.py"
    script.write_text(RUNNER)
    progress = tmp_path / "progress"
    r = subprocess.run([sys.executable, str(script), str(fmu_file(model)), model,
                        str(ROOT / "tests"), str(progress)],
                       capture_output=True, text=True, timeout=900, cwd=tmp_path)
    last = progress.read_text() if progress.exists() else "(none)"
    assert r.returncode == 0, (
        f"the host process died ({r.returncode}) at: {last}\n{r.stderr[-3000:]}")
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert not out["failures"], "\n".join(out["failures"][:40])
    assert out["refused"] > 0 and out["accepted"] > 0, out
    assert "panicked" not in r.stderr, r.stderr[-3000:]


def test_the_step_copy_and_the_call_state_of_the_issue_are_refused_with_a_reason(make):
    """The two reproductions of the misuse harness, by name: the controller's internal
    copy of the step size re-signed as 1.16e-13 (it sized an 865 GB buffer), and the
    call state re-signed as StepInProgress or Fatal (accepted, then nothing but
    fmi2FreeInstance worked)."""
    import struct
    import zlib
    import math
    from fmpy.fmi1 import FMICallException
    from test_fmi_promises import start, vrs

    for model in ("armc_controller", "phantom_plant", "armc_heart"):
        fmu, rec, var = make(model)
        start(fmu)
        n = 1000
        for k in range(n):
            if model == "armc_controller":
                fmu.setReal(vrs(var, "poi"), [math.sin(k / 30), 0.5, -0.2])
            fmu.doStep(k * 0.0005, 0.0005)
        s = fmu.getFMUstate()
        blob = bytes(fmu.serializeFMUstate(s))

        def reseal(b):
            return b[:-4] + struct.pack("<I", zlib.crc32(b[:-4]))

        if model == "armc_controller":
            step = struct.pack("<d", 0.0005)
            second = blob.find(step, blob.find(step) + 1)
            assert second > 0
            forged = blob[:second] + struct.pack("<d", 1.16e-13) + blob[second + 8:]
            with pytest.raises(FMICallException):
                fmu.deSerializeFMUstate(reseal(forged))
            assert "where the settings give 5e-4" in rec.text(), rec.text()[-2000:]
        # The call state is the byte before the time reached and the start time.
        t = (n - 1) * 0.0005 + 0.0005
        k = blob.rfind(struct.pack("<dd", t, 0.0))
        assert k > 0
        for code, name in ((3, "StepInProgress"), (8, "Fatal")):
            forged = blob[:k - 1] + bytes([code]) + blob[k:]
            with pytest.raises(FMICallException):
                fmu.deSerializeFMUstate(reseal(forged))
            assert f"its call state is {name}" in rec.text(), rec.text()[-2000:]
        # The honest state still restores and steps.
        fmu.setFMUstate(fmu.deSerializeFMUstate(blob))
        fmu.doStep(t, 0.0005)
        fmu.freeFMUstate(s)
