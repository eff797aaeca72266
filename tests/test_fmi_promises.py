"""What the three FMUs promise in their modelDescription, held against misuse: the
regressions of issue 9 (a misuse harness aborted the host three ways; 33 checks failed).
Each test drives the real FMUs through FMPy's low-level FMU2Slave."""

import ctypes
import os
import random
import resource
import subprocess
import sys
import zipfile
from ctypes import byref, c_size_t, create_string_buffer

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2CoSimulation, fmi2FMUstate, fmi2True, fmi2False

from conftest import ALL_FMUS, FMI2_FUNCTIONS, ROOT, InstanceLog, fmu_file

H = 0.0005
ERROR = 3


@pytest.fixture(scope="module")
def unzipped(tmp_path_factory):
    """Each FMU unzipped once: (folder, model description, name -> variable)."""
    out = {}
    for name in ALL_FMUS:
        d = tmp_path_factory.mktemp(name)
        with zipfile.ZipFile(fmu_file(name)) as z:
            z.extractall(d)
        md = read_model_description(str(fmu_file(name)))
        out[name] = (d, md, {v.name: v for v in md.modelVariables})
    return out


@pytest.fixture
def make(unzipped):
    """make(model, instance name, resources=True) -> (FMU2Slave, its log, variables)."""
    made = []

    def factory(model, name=None, resources=True, logging_on=False):
        d, md, var = unzipped[model]
        name = name or f"{model}-{len(made)}"
        rec = InstanceLog(name)
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=str(d), modelIdentifier=model,
                        instanceName=name)
        if resources:
            fmu.instantiate(callbacks=rec.callbacks, loggingOn=logging_on)
        else:
            # fmuResourceLocation NULL: allowed by FMI, the FMU must not guess.
            fmu.callbacks = rec.callbacks
            fmu.component = fmu.fmi2Instantiate(name.encode(), fmi2CoSimulation,
                                                md.guid.encode(), None, byref(rec.callbacks),
                                                fmi2False, fmi2True if logging_on else fmi2False)
            assert fmu.component
        made.append(fmu)
        return fmu, rec, var

    yield factory
    for fmu in made:
        try:
            fmu.freeInstance()
        except Exception:
            pass


def vrs(var, base):
    return [var[f"{base}[{i}]"].valueReference for i in (1, 2, 3)]


def start(fmu, stop=None, strings=None, reals=None):
    fmu.setupExperiment(startTime=0.0, stopTime=stop)
    fmu.enterInitializationMode()
    for vr, s in (strings or {}).items():
        fmu.setString([vr], [s])
    for vr, x in (reals or {}).items():
        fmu.setReal([vr], [x])
    fmu.exitInitializationMode()


# 0. Every FMI 2.0 function is there, and says what it is.

@pytest.mark.parametrize("model", ALL_FMUS + ["armc_controller_proxy"])
def test_all_34_fmi2_functions_are_exported(model, tmp_path):
    with zipfile.ZipFile(fmu_file(model)) as z:
        z.extract(f"binaries/linux64/{model}.so", tmp_path)
    lib = ctypes.CDLL(str(tmp_path / "binaries" / "linux64" / f"{model}.so"))
    missing = [f for f in FMI2_FUNCTIONS if not hasattr(lib, f)]
    assert not missing, missing
    for name, says in (("fmi2GetVersion", b"2.0"), ("fmi2GetTypesPlatform", b"default")):
        f = getattr(lib, name)
        f.restype = ctypes.c_char_p
        assert f() == says, (model, name)


# 1. Dropouts enter the controller; nothing else takes NaN or infinity.

def test_a_dropout_enters_the_controller_and_only_where_nan_has_a_meaning(make):
    """A NaN in `poi` is a missing sample: the controller goes on from what it knew (the
    POI held still at x = 1 mm, so its prediction stays there), where reading the NaN
    as a number, 0 say, would pull the prediction 1 mm towards the origin (the control
    run below shows that it would)."""
    runs = {}
    for label, missing in (("nan", float("nan")), ("zero", 0.0)):
        c, rec, var = make("armc_controller")
        start(c)
        poi, q = vrs(var, "poi"), vrs(var, "q")
        pred, t, worst = vrs(var, "poi_pred"), 0.0, 0.0
        for k in range(4000):  # 2 s: 40 dropouts of 5 ms
            sample = [1.0, 2.0, 3.0] if k % 50 > 10 else [missing, 2.0, 3.0]
            c.setReal(poi, sample)
            c.doStep(t, H)
            t += H
            if k >= 1000:  # once the predictor has the record
                worst = max(worst, abs(c.getReal(pred)[0] - 1.0))
        runs[label] = (worst, c.getReal(vrs(var, "tau")), c, rec, var)
    assert runs["zero"][0] > 0.2, runs["zero"][0]  # the control: a 0 would show
    assert runs["nan"][0] < 0.02 * runs["zero"][0], (runs["nan"][0], runs["zero"][0])
    assert np.all(np.isfinite(runs["nan"][1]))
    _, _, c, rec, var = runs["nan"]
    poi, q = vrs(var, "poi"), vrs(var, "q")
    for bad_vr, bad in ((q[0], float("nan")), (poi[0], float("inf")), (poi[1], 1e308),
                        (q[1], -1e308)):
        with pytest.raises(FMICallException):
            c.setReal([bad_vr], [bad])
    assert "refused" in rec.text()
    assert "NaN:" in var["poi[1]"].description
    assert "NaN" not in var["q[1]"].description


def test_the_heart_record_fmu_says_its_output_may_be_nan(unzipped):
    _, _, var = unzipped["armc_heart"]
    assert "NaN: a dropout" in var["poi[1]"].description


# 2. A state pointer that is not one of ours is refused unread.

def test_a_foreign_fmu_state_is_refused_without_touching_it(make):
    heart, _, _ = make("armc_heart")
    start(heart)
    hstate = heart.getFMUstate()
    c, rec, _ = make("armc_controller")
    start(c)
    with pytest.raises(FMICallException):
        c.setFMUstate(hstate)  # another FMU's state: 152 bytes where 1900 are read
    junk = create_string_buffer(b"\xff" * 4096)
    forged = fmi2FMUstate(ctypes.addressof(junk))
    for call in (lambda: c.setFMUstate(forged), lambda: c.freeFMUstate(forged),
                 lambda: c.serializeFMUstate(forged)):
        with pytest.raises(FMICallException):
            call()
    # A state freed already (a dangling handle), and handles not handed out (yet): a
    # state handle is opaque, not the state's address.
    own = c.getFMUstate()
    h = own.value
    c.freeFMUstate(own)
    for s in (fmi2FMUstate(h), fmi2FMUstate(h + 16), fmi2FMUstate(h + 16000)):
        with pytest.raises(FMICallException):
            c.setFMUstate(s)
    assert "was not made by this FMU" in rec.text()
    # The controller is untouched and still steps.
    c.doStep(0.0, H)
    heart.freeFMUstate(hstate)



def test_a_state_belongs_to_the_instance_that_made_it(make):
    """Another instance of the same FMU can neither overwrite, restore, serialize nor
    free a state (a misuse harness had one plant's fmi2GetFMUstate overwrite another's
    saved state, and free it); the bytes move by serialization instead."""
    a, rec, var = make("phantom_plant", "A")
    b, _, _ = make("phantom_plant", "B")
    start(a)
    start(b)
    q1 = var["q[1]"].valueReference
    b.setReal([var["tau[1]"].valueReference], [0.3])
    b.doStep(0.0, 0.01)
    saved_q = b.getReal([q1])[0]
    sb = b.getFMUstate()
    alias = fmi2FMUstate(sb.value)
    for call in (lambda: a.fmi2GetFMUstate(a.component, byref(alias)),
                 lambda: a.setFMUstate(sb), lambda: a.serializeFMUstate(sb),
                 lambda: a.freeFMUstate(fmi2FMUstate(sb.value))):
        with pytest.raises(FMICallException):
            call()
    assert "belongs to another instance" in rec.text(), rec.text()
    # B's state is B's still: it restores t = 0.01 and its q[1].
    b.doStep(0.01, 0.01)
    b.setFMUstate(sb)
    assert b.getReal([q1])[0] == saved_q != 0.0
    # By serialization a state moves to A as a state of A's own.
    bytes_ = b.serializeFMUstate(sb)
    sa = a.deSerializeFMUstate(bytes_)
    a.setFMUstate(sa)
    assert a.getReal([q1])[0] == saved_q
    a.freeFMUstate(sa)
    b.freeFMUstate(sb)

# 3. Records are read within bounds: no device, no FIFO, no monster.

@pytest.mark.parametrize("model", ["armc_controller", "armc_heart"])
def test_data_file_that_is_not_a_regular_file_is_refused(make, model, tmp_path):
    fifo = tmp_path / "fifo.csv"
    os.mkfifo(fifo)
    big = tmp_path / "big.csv"
    with open(big, "wb") as f:
        f.truncate(600 << 20)  # sparse: 600 MiB that take no disk
    for path, why in (("/dev/zero", "not a regular file"), (fifo, "not a regular file"),
                      (big, "over the 512 MiB")):
        fmu, rec, var = make(model)
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        if model == "armc_controller":
            fmu.setString([var["reference"].valueReference], ["exact"])
        fmu.setString([var["data_file"].valueReference], [str(path)])
        with pytest.raises(FMICallException):
            fmu.exitInitializationMode()
        assert why in rec.text(), rec.text()


# 5. canHandleVariableCommunicationStepSize says what each FMU does.

def test_variable_step_sizes_are_declared_as_handled(unzipped, make):
    flags = {m: unzipped[m][1].coSimulation.canHandleVariableCommunicationStepSize
             for m in ALL_FMUS}
    assert flags == {"phantom_plant": True, "armc_controller": False, "armc_heart": True}
    p, _, var = make("phantom_plant")
    start(p)
    t = 0.0
    for h in (0.0005, 0.001, 0.00025, 0.01, 1.0):
        p.doStep(t, h)
        t += h
    assert np.all(np.isfinite(p.getReal(vrs(var, "q"))))
    c, rec, _ = make("armc_controller")
    start(c)
    with pytest.raises(FMICallException):
        c.doStep(0.0, 0.001)
    assert "canHandleVariableCommunicationStepSize = false" in rec.text()


# 6. stopTime is enforced, and the refusal changes nothing.

@pytest.mark.parametrize("model", ALL_FMUS)
def test_stop_time_is_enforced(make, model):
    fmu, rec, var = make(model)
    start(fmu, stop=0.01)
    out = [v.valueReference for v in var.values()
           if v.causality == "output" and v.type == "Real"][:3]
    t = 0.0
    for _ in range(20):
        fmu.doStep(t, H)
        t += H
    before = fmu.getReal(out)
    with pytest.raises(FMICallException):
        fmu.doStep(t, H)
    assert "past stopTime" in rec.text()
    assert fmu.getReal(out) == before


# 7. Debug logging: categories as FMI 2.0 says.

def test_debug_logging_switches_exactly_the_categories_named(make):
    p, rec, _ = make("phantom_plant", logging_on=True)
    n = len(rec.messages)  # "instantiated", with logging on
    p.setDebugLogging(False, [])  # everything off
    start(p)
    p.doStep(0.0, H)
    assert rec.messages[n:] == []
    p.setDebugLogging(True, ["logEvents"])
    p.doStep(H, H)
    p.reset()
    cats = {m[2] for m in rec.messages[n:]}
    assert cats == {"logEvents"}, rec.messages  # logCalls stayed off
    assert "reset to start values" in rec.text()


# 8. Past the end of its record the heart FMU says so, once.

def test_playing_past_the_record_end_is_logged_once(make, tmp_path):
    short = tmp_path / "short.csv"
    short.write_text("t,x,y,z\n" + "".join(f"{k / 100:.2f},{k},0,0\n" for k in range(101)))
    heart, rec, var = make("armc_heart", logging_on=True)
    start(heart, strings={var["data_file"].valueReference: str(short)})
    t = 0.0
    for _ in range(3000):  # 1.5 s on a 1 s record
        heart.doStep(t, H)
        t += H
    past = [m for m in rec.messages if "past the record's last sample" in m[3]]
    assert len(past) == 1, rec.messages
    assert heart.getReal(vrs(var, "poi")) == [100.0, 0.0, 0.0]


# 9. Resources only from the FMU's own location.

@pytest.mark.parametrize("model", ["armc_controller", "armc_heart"])
def test_without_a_resource_location_nothing_is_read_from_the_working_folder(
        make, model, tmp_path, monkeypatch):
    decoy = tmp_path / "heart_default.csv"
    decoy.write_text("t,x,y,z\n0,9,9,9\n0.5,9,9,9\n")
    monkeypatch.chdir(tmp_path)
    fmu, rec, var = make(model, resources=False)
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    if model == "armc_controller":
        fmu.setString([var["reference"].valueReference], ["exact"])
    with pytest.raises(FMICallException):
        fmu.exitInitializationMode()
    assert "no fmuResourceLocation" in rec.text()


# 10. Serialized states: any sufficient buffer, and corruption is caught.

def test_a_serialized_state_fits_a_larger_buffer_and_every_bit_flip_is_refused(make):
    c, rec, var = make("armc_controller")
    start(c)
    poi = vrs(var, "poi")
    for k in range(300):
        c.setReal(poi, [np.sin(k / 30), 0.5, -0.2])
        c.doStep(k * H, H)
    state = c.getFMUstate()
    size = c_size_t()
    c.fmi2SerializedFMUstateSize(c.component, state, byref(size))
    big = create_string_buffer(size.value + 1000)
    c.fmi2SerializeFMUstate(c.component, state, big, size.value + 1000)  # larger: fine
    blob = big.raw[:size.value]
    assert blob == c.serializeFMUstate(state)
    # The whole larger buffer deserializes too (the record carries its length).
    again = c.deSerializeFMUstate(big.raw)
    c.setFMUstate(again)
    rng = random.Random(7)
    refused = 0
    for _ in range(300):
        bit = rng.randrange(8 * len(blob))
        bad = bytearray(blob)
        bad[bit // 8] ^= 1 << (bit % 8)
        try:
            c.deSerializeFMUstate(bytes(bad))
        except FMICallException:
            refused += 1
    assert refused == 300
    assert "checksum" in rec.text()


# 11. One copy of a record, shared by the instances that play it.

def test_instances_of_one_record_share_it(make):
    def rss_mb():
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * resource.getpagesize() / 2**20

    first, _, _ = make("armc_heart")
    start(first)
    base = rss_mb()
    for _ in range(50):
        h, _, _ = make("armc_heart")
        start(h)
    grown = rss_mb() - base
    # One parsed copy of the 60 s default record is about 4 MB: 50 copies were 200 MB.
    assert grown < 40, f"{grown:.0f} MB for 50 instances"


# 12. Long steps of the plant: integrated, not a panic with a misleading message.

def test_a_plant_step_of_a_second_is_integrated(make):
    p, rec, var = make("phantom_plant")
    start(p)
    p.doStep(0.0, 1.0)
    assert np.all(np.isfinite(p.getReal(vrs(var, "q"))))
    with pytest.raises(FMICallException):
        p.doStep(1.0, 5000.0)  # 5 million sub-steps: refused, with the reason
    assert "sub-steps" in rec.text()
    assert "positive definite" not in rec.text()


def test_the_host_process_survives_the_misuse_and_prints_nothing(tmp_path):
    """The misuse above in a fresh process: it exits 0 and writes nothing on stderr (no
    panic message, no backtrace)."""
    script = tmp_path / "misuse.py"
    script.write_text(f"""
import sys
sys.path.insert(0, {str(ROOT / 'tests')!r})
import pytest
sys.exit(pytest.main(["-q", "-p", "no:cacheprovider", {str(ROOT / 'tests' / 'test_fmi_promises.py')!r},
                      "-k", "foreign or not_a_regular or step_of_a_second or bit_flip"]))
""")
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                       timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "panicked" not in r.stderr and "backtrace" not in r.stderr, r.stderr


# The FMU's binary unpacked and loaded with ctypes, fmi2Instantiate typed: the start of
# the raw-call scripts below (they need `path` and `model`).
LOAD_SO = r"""
d = pathlib.Path(tempfile.mkdtemp())
zipfile.ZipFile(path).extractall(d)
md = read_model_description(path)
so = C.CDLL(str(d / "binaries" / "linux64" / f"{model}.so"))
so.fmi2Instantiate.restype = C.c_void_p
so.fmi2Instantiate.argtypes = [C.c_char_p, C.c_int, C.c_char_p, C.c_char_p, C.c_void_p,
                               C.c_int, C.c_int]
"""

HUGE_COUNT = r"""
import ctypes as C, mmap, sys, zipfile, tempfile, pathlib
from fmpy import read_model_description
path, model, fn = sys.argv[1:4]
""" + LOAD_SO + r"""LOG = C.CFUNCTYPE(None, C.c_void_p, C.c_char_p, C.c_int, C.c_char_p, C.c_char_p)(
    lambda *a: None)
class CB(C.Structure):
    _fields_ = [("logger", C.c_void_p), ("alloc", C.c_void_p), ("free", C.c_void_p),
                ("step", C.c_void_p), ("env", C.c_void_p)]
cb = CB(C.cast(LOG, C.c_void_p), None, None, None, None)
c = so.fmi2Instantiate(b"huge", 1, md.guid.encode(), (d / "resources").as_uri().encode(),
                       C.byref(cb), 0, 0)
assert c
n = 2 ** 31
flags = mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS | 0x4000  # MAP_NORESERVE: all zeros
a = mmap.mmap(-1, 8 * n, flags=flags)
b = mmap.mmap(-1, 8 * n, flags=flags)
addr = lambda m: C.c_void_p(C.addressof(C.c_char.from_buffer(m)))
f = getattr(so, fn)
if fn == "fmi2SetDebugLogging":
    f.argtypes = [C.c_void_p, C.c_int, C.c_size_t, C.c_void_p]
    status = f(c, 1, n, addr(a))
else:
    f.argtypes = [C.c_void_p, C.c_void_p, C.c_size_t, C.c_void_p]
    status = f(c, addr(a), n, addr(b))
print(status)
"""


@pytest.mark.parametrize("model, fn", [
    ("phantom_plant", "fmi2GetString"), ("phantom_plant", "fmi2SetString"),
    ("phantom_plant", "fmi2SetDebugLogging"), ("armc_heart", "fmi2GetString"),
    ("armc_controller", "fmi2SetString"),
])
def test_a_huge_count_is_refused_not_an_abort(tmp_path, model, fn):
    """2^31 value references (all 0: no String variable of the plant has it) or NULL
    categories: each call reserved room for the whole count first, and the allocator's
    failure aborted the host (found by a misuse harness)."""
    script = tmp_path / "huge.py"
    script.write_text(HUGE_COUNT)
    r = subprocess.run([sys.executable, str(script), str(fmu_file(model)), model, fn],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.strip() == str(ERROR), r.stdout
    assert "memory allocation" not in r.stderr, r.stderr


def test_a_short_file_of_a_very_long_record_is_refused(make, tmp_path):
    """Three rows 10^7 s apart: resampling to 2 kHz asked for 320 GB and aborted the
    host; now fmi2ExitInitializationMode refuses it and says why."""
    f = tmp_path / "slow.csv"
    f.write_text("t,x,y,z\n0,1,2,3\n10000000,4,5,6\n20000000,1,1,1\n")
    fmu, rec, var = make("armc_heart")
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.setString([var["data_file"].valueReference], [str(f)])
    with pytest.raises(FMICallException):
        fmu.exitInitializationMode()
    assert "values a resampled record may hold" in rec.text(), rec.text()


@pytest.mark.parametrize("model", ["phantom_plant", "armc_heart", "armc_controller"])
def test_a_defined_tolerance_must_be_one(make, model):
    fmu, rec, _ = make(model)
    for bad in (-1.0, 0.0, float("nan"), float("inf")):
        with pytest.raises(FMICallException):
            fmu.setupExperiment(tolerance=bad, startTime=0.0)
    assert "must be finite and > 0" in rec.text(), rec.text()
    fmu.setupExperiment(tolerance=1e-6, startTime=0.0)  # a real one, then on as usual
    fmu.enterInitializationMode()


def test_a_freed_instance_handle_never_reaches_another_instance(make):
    """An instance's address came back for the next instance (49 of 50 times), so a
    stale handle terminated another instance with fmi2OK (found by a misuse harness).
    A handle is now never handed out twice."""
    for k in range(20):
        a, _, _ = make("phantom_plant", f"gone{k}")
        start(a)
        stale = a.component
        a.fmi2FreeInstance(stale)  # FMPy's freeInstance would also unload the library
        a.component = None
        b, _, var = make("phantom_plant", f"live{k}")
        start(b)
        assert b.component != stale
        with pytest.raises(FMICallException):
            b.fmi2Terminate(stale)
        b.doStep(0.0, H)  # B was not terminated
        assert b.getReal([var["q[1]"].valueReference])[0] == 0.0


REENTRY = r"""
import ctypes as C, sys, zipfile, tempfile, pathlib
from fmpy import read_model_description
path, model, mode = sys.argv[1:4]
""" + LOAD_SO + r"""for f in ("fmi2FreeInstance", "fmi2Terminate", "fmi2EnterInitializationMode",
          "fmi2ExitInitializationMode"):
    getattr(so, f).argtypes = [C.c_void_p]
so.fmi2SetupExperiment.argtypes = [C.c_void_p, C.c_int, C.c_double, C.c_double, C.c_int,
                                   C.c_double]
so.fmi2DoStep.argtypes = [C.c_void_p, C.c_double, C.c_double, C.c_int]
so.fmi2SetDebugLogging.argtypes = [C.c_void_p, C.c_int, C.c_size_t,
                                   C.POINTER(C.c_char_p)]
state = {"c": None, "done": False, "messages": []}
def log(env, name, status, category, message, text):
    # The FMUs log ("%s", text): on x86-64 the variadic text comes as a 6th argument.
    m = (text if message == b"%s" else message).decode()
    state["messages"].append(m)
    if "fmi2DoStep" in m and not state["done"]:
        state["done"] = True
        if mode == "free":
            so.fmi2FreeInstance(state["c"])
        else:
            print("inner", so.fmi2DoStep(state["c"], 0.0, 0.0005, 1))
LOG = C.CFUNCTYPE(None, C.c_void_p, C.c_char_p, C.c_int, C.c_char_p, C.c_char_p,
                 C.c_char_p)(log)
class CB(C.Structure):
    _fields_ = [("logger", C.c_void_p), ("alloc", C.c_void_p), ("free", C.c_void_p),
                ("step", C.c_void_p), ("env", C.c_void_p)]
cb = CB(C.cast(LOG, C.c_void_p), None, None, None, None)
c = so.fmi2Instantiate(b"reentry", 1, md.guid.encode(), (d / "resources").as_uri().encode(),
                       C.byref(cb), 0, 1)
state["c"] = c
assert so.fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0) == 0
assert so.fmi2EnterInitializationMode(c) == 0
assert so.fmi2ExitInitializationMode(c) == 0
cats = (C.c_char_p * 1)(b"logCalls")
assert so.fmi2SetDebugLogging(c, 1, 1, cats) == 0
print("outer", so.fmi2DoStep(c, 0.0, 0.0005, 1))
print("after", so.fmi2Terminate(c))
print("said", any("called while another call" in m for m in state["messages"]))
"""


@pytest.mark.parametrize("model", ["phantom_plant", "armc_controller"])
@pytest.mark.parametrize("mode", ["free", "reenter"])
def test_a_call_from_the_logger_never_reaches_a_running_instance(tmp_path, model, mode):
    """fmi2FreeInstance called from the logger while fmi2DoStep ran on the same
    instance freed it under the running step (valgrind: invalid reads and writes in
    the freed block; found by a misuse harness). The free now waits for the step to
    return, and any other call re-entering a running instance is refused."""
    script = tmp_path / "reentry.py"
    script.write_text(REENTRY)
    r = subprocess.run([sys.executable, str(script), str(fmu_file(model)), model, mode],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    out = dict(line.split(" ", 1) for line in r.stdout.strip().splitlines())
    assert out["outer"] == "0", r.stdout
    if mode == "free":
        assert out["after"] == str(ERROR), r.stdout  # freed once the step returned
    else:
        assert out["inner"] == str(ERROR) and out["said"] == "True", r.stdout
        assert out["after"] == "0", r.stdout
    assert "panicked" not in r.stderr, r.stderr


def test_a_re_signed_state_out_of_range_is_refused(make):
    """The checksum shows a state was not damaged, not that its writer kept the ranges:
    a plant state edited to substeps = 0 or max_substep = NaN and re-signed was
    restored with fmi2OK and stepped (found by a misuse harness)."""
    import struct
    import zlib
    fmu, rec, var = make("phantom_plant")
    start(fmu)
    s = fmu.getFMUstate()
    good = bytes(fmu.serializeFMUstate(s))
    k = good.find(b"\x04" + struct.pack("<d", 0.001))  # substeps 4, max_substep 1 ms
    assert k > 0
    for edit, name in ((good[:k] + b"\x00" + good[k + 1:], "substeps"),
                       (good[:k + 1] + struct.pack("<d", float("nan")) + good[k + 9:],
                        "max_substep")):
        forged = edit[:-4] + struct.pack("<I", zlib.crc32(edit[:-4]))
        with pytest.raises(FMICallException):
            fmu.deSerializeFMUstate(forged)
        assert f"refused: {name}" in rec.text(), rec.text()
    # The honest bytes still restore, and the instance still steps.
    fmu.setFMUstate(fmu.deSerializeFMUstate(good))
    fmu.doStep(0.0, H)
    fmu.freeFMUstate(s)


def test_a_record_line_longer_than_any_record_is_refused_by_its_number(make, tmp_path):
    """A header of 100 MB of commas made the record reader ask for 6.4 GB (and abort
    the host under a memory limit); a line over 64 KiB is now refused as it is read."""
    f = tmp_path / "commas.csv"
    f.write_text("t,x,y,z" + "," * (1 << 20) + "\n0,1,2,3\n")
    for model in ("armc_heart", "armc_controller"):
        fmu, rec, var = make(model)
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.setString([var["data_file"].valueReference], [str(f)])
        if model == "armc_controller":
            fmu.setString([var["reference"].valueReference], ["exact"])
        with pytest.raises(FMICallException):
            fmu.exitInitializationMode()
        assert "line 1 is longer than 65536 bytes" in rec.text(), rec.text()


def test_a_state_of_another_fmu_never_names_one_of_this_ones(make):
    """State handles were counted in each library, so the heart's first state and the
    plant's first state were both 0x18, and the plant restored its own state when given
    the heart's (fmi2OK; found by a second misuse harness). Handles are now unique in
    the process whatever FMU or copy of a library hands them out."""
    p, rec, var = make("phantom_plant")
    h, _, _ = make("armc_heart")
    start(p)
    start(h)
    sp, sh = p.getFMUstate(), h.getFMUstate()
    assert sp.value != sh.value
    p.doStep(0.0, 0.01)
    with pytest.raises(FMICallException):
        p.setFMUstate(sh)
    with pytest.raises(FMICallException):
        h.freeFMUstate(fmi2FMUstate(sp.value))
    assert "was not made by this FMU" in rec.text(), rec.text()
    p.setFMUstate(sp)  # its own still restores
    p.freeFMUstate(sp)
    h.freeFMUstate(sh)
