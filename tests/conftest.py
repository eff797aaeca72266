"""Shared fixtures for the FMPy suites: where the bundled FMUs are, an unzipped copy,
a logger that records what an FMU says, and a helper to make low-level instances."""

import os
import shutil
import socket
import time
import zipfile
from ctypes import byref
from pathlib import Path

import pytest
from fmpy import read_model_description
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)
from fmpy.logging import addLoggerProxy
from fmpy import calloc, free

ROOT = Path(__file__).resolve().parents[1]
FMU_DIR = Path(os.environ.get("ARMC_FMU_DIR", ROOT / "target" / "fmu"))
ARMC = Path(os.environ.get("ARMC_BIN", ROOT / "target" / "release" / "armc"))
ALL_FMUS = ["phantom_plant", "armc_controller", "armc_heart"]

#: The FMI 2.0 functions a Co-Simulation FMU exports: the 25 common ones and the 9 of
#: Co-Simulation (FMI 2.0.4, section 2.1 and 4.2).
FMI2_FUNCTIONS = [
    "fmi2GetTypesPlatform", "fmi2GetVersion", "fmi2SetDebugLogging", "fmi2Instantiate",
    "fmi2FreeInstance", "fmi2SetupExperiment", "fmi2EnterInitializationMode",
    "fmi2ExitInitializationMode", "fmi2Terminate", "fmi2Reset", "fmi2GetReal",
    "fmi2GetInteger", "fmi2GetBoolean", "fmi2GetString", "fmi2SetReal", "fmi2SetInteger",
    "fmi2SetBoolean", "fmi2SetString", "fmi2GetFMUstate", "fmi2SetFMUstate",
    "fmi2FreeFMUstate", "fmi2SerializedFMUstateSize", "fmi2SerializeFMUstate",
    "fmi2DeSerializeFMUstate", "fmi2GetDirectionalDerivative",
    "fmi2SetRealInputDerivatives", "fmi2GetRealOutputDerivatives", "fmi2DoStep",
    "fmi2CancelStep", "fmi2GetStatus", "fmi2GetRealStatus", "fmi2GetIntegerStatus",
    "fmi2GetBooleanStatus", "fmi2GetStringStatus",
]
assert len(FMI2_FUNCTIONS) == 34

#: CI sets ARMC_NO_SKIP=1: a test that cannot run there fails instead of being skipped
#: (a skip nobody reads is a test that does not run).
NO_SKIP = os.environ.get("ARMC_NO_SKIP") == "1"


def skip_unless_ci(why):
    """Skip with `why` (what is missing, in one line), or fail under ARMC_NO_SKIP=1."""
    if NO_SKIP:
        pytest.fail(f"ARMC_NO_SKIP=1 (CI) but {why}")
    pytest.skip(why)


_SKIPPED = []


def pytest_runtest_logreport(report):
    if report.skipped:
        _SKIPPED.append(report.nodeid)


def pytest_sessionfinish(session, exitstatus):
    """Under ARMC_NO_SKIP=1 any skip, whoever raised it, fails the run."""
    if NO_SKIP and _SKIPPED:
        print(f"\nARMC_NO_SKIP=1 (CI) but {len(_SKIPPED)} tests were skipped:")
        for n in _SKIPPED:
            print(f"  {n}")
        session.exitstatus = 1


def free_port():
    """A TCP port on 127.0.0.1 that was free a moment ago (for a server to listen on)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_ready(proc, word="hosting", seconds=30):
    """Read a started armc process's stderr until a line has `word` ("hosting" for
    `armc serve`, "routing" for `armc router`), bounded in time; the line."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if word in line:
            return line
        if proc.poll() is not None:
            raise RuntimeError(f"{proc.args} exited: {proc.stderr.read()}")
    raise RuntimeError(f"{proc.args} did not say {word!r} within {seconds} s")


def fmu_file(name):
    path = FMU_DIR / f"{name}.fmu"
    if not path.exists():
        pytest.fail(f"{path} is missing: run `cargo run --release -- bundle` first")
    return path


@pytest.fixture(scope="session")
def plant_fmu():
    return fmu_file("phantom_plant")


@pytest.fixture(scope="session")
def plant_md(plant_fmu):
    return read_model_description(str(plant_fmu))


@pytest.fixture(scope="session")
def plant_dir(plant_fmu, tmp_path_factory):
    d = tmp_path_factory.mktemp("phantom_plant")
    with zipfile.ZipFile(plant_fmu) as z:
        z.extractall(d)
    yield d
    shutil.rmtree(d, ignore_errors=True)


@pytest.fixture(scope="session")
def vr(plant_md):
    """Value reference by variable name."""
    return {v.name: v.valueReference for v in plant_md.modelVariables}


class LogRecorder:
    """An fmi2CallbackFunctions whose logger records (instance, status, category, message).

    FMPy's C proxy, which formats the variadic message ("%s", msg) before calling
    Python, keeps one logger per process: so there is one recorder, and each instance
    gets a view of its own messages (see InstanceLog)."""

    def __init__(self):
        self.messages = []
        self._logger = fmi2CallbackLoggerTYPE(self._log)
        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = self._logger
        self.callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self.callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(byref(self.callbacks))

    def _log(self, env, instance, status, category, message):
        self.messages.append(
            (instance.decode(), status, category.decode(), message.decode())
        )


RECORDER = LogRecorder()


class InstanceLog:
    """The messages one instance logged since it was made."""

    def __init__(self, name):
        self.name = name
        self.start = len(RECORDER.messages)
        self.callbacks = RECORDER.callbacks

    @property
    def messages(self):
        return [m for m in RECORDER.messages[self.start :] if m[0] == self.name]

    def text(self):
        return "\n".join(m[3] for m in self.messages)


@pytest.fixture
def make_plant(plant_md, plant_dir):
    """Factory for instantiated low-level FMU2Slave objects; frees them afterwards."""
    made = []

    def make(name="plant", guid=None, logging_on=False):
        rec = InstanceLog(name)
        fmu = FMU2Slave(
            guid=guid or plant_md.guid,
            unzipDirectory=str(plant_dir),
            modelIdentifier=plant_md.coSimulation.modelIdentifier,
            instanceName=name,
        )
        fmu.instantiate(callbacks=rec.callbacks, loggingOn=logging_on)
        made.append(fmu)
        return fmu, rec

    yield make
    for fmu in made:
        try:
            fmu.freeInstance()
        except Exception:
            pass
