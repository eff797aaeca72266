"""The Zenoh bridge from Python: FMPy drives the controller's proxy FMU against an
`armc serve` the test starts on 127.0.0.1, and an independent client speaks the wire
format (JSON frames) with the eclipse-zenoh package."""

import json
import os
import socket
import subprocess
import time
import zipfile

import numpy as np
import pytest
import zenoh
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.validation import validate_fmu

from conftest import ARMC, ROOT, InstanceLog, fmu_file
from test_closed_loop import DATA, loop

H = 0.0005


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_ready(proc, seconds=30):
    """Read the server's stderr until it says it is hosting (bounded in time)."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if "hosting" in line:
            return line
        if proc.poll() is not None:
            raise RuntimeError(f"armc serve exited: {proc.stderr.read()}")
    raise RuntimeError("armc serve did not become ready")


@pytest.fixture(scope="module")
def server():
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    proc = subprocess.Popen(
        [str(ARMC), "serve", "--name", "pytest", "--listen", endpoint, "--seconds", "600"],
        stderr=subprocess.PIPE, text=True,
    )
    try:
        line = wait_ready(proc)
        os.environ["ARMC_BRIDGE_CONNECT"] = endpoint
        os.environ["ARMC_BRIDGE_SERVER"] = "pytest"
        yield {"endpoint": endpoint, "name": "pytest", "banner": line}
    finally:
        proc.terminate()
        proc.wait(timeout=10)
        os.environ.pop("ARMC_BRIDGE_CONNECT", None)
        os.environ.pop("ARMC_BRIDGE_SERVER", None)


@pytest.fixture(scope="module")
def record():
    return np.genfromtxt(DATA, delimiter=",", skip_header=1)


def test_the_proxy_fmu_validates_and_keeps_the_targets_guid():
    proxy, target = fmu_file("armc_controller_proxy"), fmu_file("armc_controller")
    assert validate_fmu(str(proxy)) == []
    md, tmd = read_model_description(str(proxy)), read_model_description(str(target))
    assert md.guid == tmd.guid
    assert md.coSimulation.modelIdentifier == "armc_controller_proxy"
    assert not md.coSimulation.canGetAndSetFMUstate
    names = {v.name for v in md.modelVariables}
    assert {v.name for v in tmd.modelVariables} < names
    assert {"bridge.delay", "bridge.loss", "bridge.timeout", "bridge.endpoint", "bridge.age"} <= names


def test_fmpy_runs_the_remote_controller_bit_for_bit(server, record, tmp_path):
    local = loop("rls-correlated", record, tmp_path / "l", seconds=1.5, warmup=0.5)
    remote = loop("rls-correlated", record, tmp_path / "r", seconds=1.5, warmup=0.5,
                  controller="armc_controller_proxy")
    assert remote == local  # lock-step: the same floats
    # An emulated 10 ms round trip changes the result (the torque comes late).
    late = loop("rls-correlated", record, tmp_path / "d", seconds=1.5, warmup=0.5,
                controller="armc_controller_proxy", params={"bridge.mode": 1, "bridge.delay": 0.01})
    assert late != local


def proxy_instance(tmp_path, name):
    path = fmu_file("armc_controller_proxy")
    d = tmp_path / name
    with zipfile.ZipFile(path) as z:
        z.extractall(d)
    md = read_model_description(str(path))
    log = InstanceLog(name)
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=str(d),
                    modelIdentifier="armc_controller_proxy", instanceName=name)
    return fmu, log, {v.name: v.valueReference for v in md.modelVariables}


def test_an_absent_server_fails_instantiate_with_a_log_line(tmp_path, monkeypatch):
    port = free_port()
    monkeypatch.setenv("ARMC_BRIDGE_CONNECT", f"tcp/127.0.0.1:{port}")
    fmu, log, _ = proxy_instance(tmp_path, "absent")
    t0 = time.monotonic()
    with pytest.raises(Exception):
        fmu.instantiate(callbacks=log.callbacks)
    assert time.monotonic() - t0 < 10
    assert f"127.0.0.1:{port}" in log.text(), log.messages


def test_refused_values_are_fmi2error_with_a_message(server, tmp_path):
    fmu, log, vr = proxy_instance(tmp_path, "refuse")
    fmu.instantiate(callbacks=log.callbacks)
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    with pytest.raises(Exception):
        fmu.setReal([vr["bridge.loss"]], [1.5])
    assert "bridge.loss" in log.text()
    with pytest.raises(Exception):
        fmu.setReal([vr["tau[1]"]], [1.0])  # an output
    fmu.exitInitializationMode()
    fmu.terminate()
    fmu.freeInstance()


def frame(body, seq, guid, instance=0):
    env = {"version": 1, "guid": guid, "instance": instance, "seq": seq, "body": body}
    return b"ARMBJ" + json.dumps(env).encode()


def ask(session, key, payload):
    replies = list(session.get(key, payload=payload, timeout=5.0))
    assert len(replies) == 1, replies
    raw = bytes(replies[0].ok.payload.to_bytes())
    assert raw[:5] == b"ARMBJ"
    return json.loads(raw[5:])


def test_a_python_client_speaks_the_wire_format(server):
    guid = read_model_description(str(fmu_file("armc_controller"))).guid
    md = read_model_description(str(fmu_file("armc_controller")))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([server["endpoint"]]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(conf) as s:
        base = f"armc/{server['name']}"
        pong = ask(s, f"{base}/ping", frame("Ping", 1, guid))
        assert pong["body"]["Pong"]["model_identifier"] == "armc_controller"
        tau = [vr[f"tau[{i}]"] for i in (1, 2, 3)]
        opened = ask(s, f"{base}/open", frame({"Open": {
            "name": "py", "start_time": 0.0, "stop_time": None,
            "sets": {"real": [[vr["step"], H]], "integer": [], "boolean": [],
                     "string": [[vr["reference"], "none"]]},
            "get": {"real": tau, "integer": [], "boolean": [], "string": []}}}, 2, guid))
        inst = opened["instance"]
        assert inst != 0 and len(opened["body"]["Opened"]["real"]) == 3
        key = f"{base}/{inst}"
        sets = {"real": [[vr["poi[1]"], 1.0], [vr["poi[2]"], 0.0], [vr["poi[3]"], 0.0]],
                "integer": [], "boolean": [], "string": []}
        get = {"real": tau, "integer": [vr["mpc_status"]], "boolean": [], "string": []}
        seq, torques = 3, []
        for k in range(20):
            r = ask(s, key, frame({"Step": {"sets": sets, "t": k * H, "h": H, "get": get}}, seq, guid, inst))
            assert r["seq"] == seq and r["instance"] == inst
            torques.append(r["body"]["Stepped"]["real"])
            seq += 1
        # A POI 1 mm away along x: the controller pushes the arm towards it.
        assert any(abs(t[0]) > 0 for t in torques)
        # Every rejection path answers with an error, by name.
        kinds = {
            "stale": ask(s, key, frame({"Step": {"sets": sets, "t": 0.0, "h": H, "get": get}}, 1, guid, inst)),
            "guid": ask(s, key, frame("Close", seq + 1, "{someone-else}", inst)),
            "version": ask(s, key, b"ARMBJ" + json.dumps({"version": 7, "guid": guid, "instance": inst,
                                                           "seq": seq + 2, "body": "Close"}).encode()),
            "garbage": ask(s, key, b"ARMBJ{not json"),
            "instance": ask(s, f"{base}/12345", frame("Close", seq + 3, guid, 12345)),
        }
        want = {"stale": "Stale", "guid": "Guid", "version": "Version", "garbage": "Malformed",
                "instance": "NoInstance"}
        for k, r in kinds.items():
            assert r["body"]["Error"]["kind"] == want[k], (k, r)
        assert ask(s, key, frame("Close", seq + 4, guid, inst))["body"] == "Closed"


def test_the_latency_study_command(server, tmp_path):
    """`armc latency` against the server this module started: the lock-step row is the
    local run; the emulated delay leaves the outputs held for delay / h steps."""
    out = subprocess.run(
        [str(ARMC), "latency", "--json", "--connect", server["endpoint"], "--server", server["name"],
         "--duration", "2", "--warmup", "1", "--delays", "0,5", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=300, check=True,
    ).stdout
    rows = json.loads(out)["rows"]
    by = {(r["run"], r["delay_ms"], r["compensation"]): r for r in rows}
    assert by[("remote-lockstep", 0, "none")]["rms_mm"] == by[("local", 0, "none")]["rms_mm"]
    assert by[("remote-emulated", 0, "none")]["rms_mm"] == by[("local", 0, "none")]["rms_mm"]
    five = by[("remote-emulated", 5, "none")]
    assert five["held"] == 10 and five["lost"] == 0 and five["age"] == pytest.approx(0.005)
    assert by[("remote-emulated", 5, "predict")]["rms_mm"] != five["rms_mm"]
    assert (tmp_path / "latency.svg").exists()
    header = (tmp_path / "latency.csv").read_text().splitlines()[0]
    assert header.startswith("run,delay_ms,compensation")


def test_any_fmu_gets_a_proxy(tmp_path):
    """`armc proxy` on the plant FMU: a valid FMU with the plant's variables and GUID
    plus the bridge's, state saving off, and no plan to compensate with."""
    subprocess.run([str(ARMC), "proxy", str(fmu_file("phantom_plant")), "--out", str(tmp_path),
                    "--connect", "tcp/127.0.0.1:7999", "--server", "lab"], check=True,
                   capture_output=True)
    path = tmp_path / "phantom_plant_proxy.fmu"
    assert validate_fmu(str(path)) == []
    md, tmd = read_model_description(str(path)), read_model_description(str(fmu_file("phantom_plant")))
    assert md.guid == tmd.guid and not md.coSimulation.canSerializeFMUstate
    with zipfile.ZipFile(path) as z:
        conf = json.loads(z.read("resources/bridge.json"))
    assert conf == {"connect": "tcp/127.0.0.1:7999", "server": "lab", "prefix": "armc"}
    start = {v.name: v.start for v in md.modelVariables}
    assert start["bridge.endpoint"] == "tcp/127.0.0.1:7999"
