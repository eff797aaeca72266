"""The Zenoh bridge from Python: FMPy drives the controller's proxy FMU against an
`armc serve` the test starts on 127.0.0.1, and an independent client speaks the wire
format (JSON frames) with the eclipse-zenoh package."""

import json
import os
import subprocess
import sys
import time
import zipfile

import numpy as np
import pytest
import zenoh
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.validation import validate_fmu

from conftest import ARMC, ROOT, InstanceLog, fmu_file, free_port, wait_ready
from test_closed_loop import DATA, loop

H = 0.0005


@pytest.fixture(scope="module")
def server():
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    proc = subprocess.Popen(
        [str(ARMC), "serve", "--name", "pytest", "--listen", endpoint, "--seconds", "600",
         "--data-dir", str(ROOT / "models"), "--lease", "30"],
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


def frame(body, seq, guid, instance="", token=""):
    env = {"version": 3, "guid": guid, "instance": instance, "token": token, "seq": seq,
           "body": body}
    return b"ARMBJ" + json.dumps(env).encode()


def ask(session, key, payload):
    replies = list(session.get(key, payload=payload, timeout=5.0))
    assert len(replies) == 1, replies
    raw = bytes(replies[0].ok.payload.to_bytes())
    assert raw[:5] == b"ARMBJ"
    return json.loads(raw[5:])


def client_config(endpoint):
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def controller_vrs():
    md = read_model_description(str(fmu_file("armc_controller")))
    return md.guid, {v.name: v.valueReference for v in md.modelVariables}


def open_none(s, base, guid, vr, seq=2, name="py"):
    tau = [vr[f"tau[{i}]"] for i in (1, 2, 3)]
    return ask(s, f"{base}/open", frame({"Open": {
        "name": name, "start_time": 0.0, "stop_time": None,
        "sets": {"real": [[vr["step"], H]], "integer": [], "boolean": [],
                 "string": [[vr["reference"], "none"]]},
        "get": {"real": tau, "integer": [], "boolean": [], "string": []}}}, seq, guid))


def test_a_refusal_names_the_file_as_the_client_did(server):
    """The hosted FMU's reason for refusing a file names it as the client did: where the
    server keeps its data directory stays on the server."""
    guid, vr = controller_vrs()
    with zenoh.open(client_config(server["endpoint"])) as s:
        r = ask(s, f"armc/{server['name']}/open", frame({"Open": {
            "name": "not-a-record", "start_time": 0.0, "stop_time": None,
            "sets": {"real": [[vr["step"], H]], "integer": [], "boolean": [],
                     "string": [[vr["reference"], "exact"],
                                [vr["data_file"], "LICENSE.phantom_25hz"]]},
            "get": {"real": [], "integer": [], "boolean": [], "string": []}}}, 2, guid))
    err = r["body"]["Error"]
    assert err["kind"] == "Fmu", err
    assert "LICENSE.phantom_25hz:1: no time column" in err["message"], err
    assert str((ROOT / "models").resolve()) not in err["message"], err


def test_a_python_client_speaks_the_wire_format(server):
    guid, vr = controller_vrs()
    with zenoh.open(client_config(server["endpoint"])) as s:
        base = f"armc/{server['name']}"
        pong = ask(s, f"{base}/ping", frame("Ping", 1, guid))
        assert pong["body"]["Pong"]["model_identifier"] == "armc_controller"
        tau = [vr[f"tau[{i}]"] for i in (1, 2, 3)]
        opened = open_none(s, base, guid, vr)
        inst, token = opened["instance"], opened["body"]["Opened"]["token"]
        assert len(inst) == 32 and len(token) == 32 and inst != token
        assert len(opened["body"]["Opened"]["values"]["real"]) == 3
        key = f"{base}/{inst}"
        sets = {"real": [[vr["poi[1]"], 1.0], [vr["poi[2]"], 0.0], [vr["poi[3]"], 0.0]],
                "integer": [], "boolean": [], "string": []}
        get = {"real": tau, "integer": [vr["mpc_status"]], "boolean": [], "string": []}
        seq, torques = 3, []
        for k in range(20):
            r = ask(s, key, frame({"Step": {"sets": sets, "t": k * H, "h": H, "get": get}}, seq,
                                  guid, inst, token))
            assert r["seq"] == seq and r["instance"] == inst
            torques.append(r["body"]["Stepped"]["real"])
            seq += 1
        # A POI 1 mm away along x: the controller pushes the arm towards it.
        assert any(abs(t[0]) > 0 for t in torques)
        # Every rejection path answers with an error, by name.
        step = {"Step": {"sets": sets, "t": 0.0, "h": H, "get": get}}
        kinds = {
            "stale": ask(s, key, frame(step, 1, guid, inst, token)),
            "guid": ask(s, key, frame("Close", seq + 1, "{someone-else}", inst, token)),
            "version": ask(s, key, b"ARMBJ" + json.dumps({"version": 7, "guid": guid, "instance": inst,
                                                           "seq": seq + 2, "body": "Close"}).encode()),
            "garbage": ask(s, key, b"ARMBJ{not json"),
            "instance": ask(s, f"{base}/{'0' * 32}", frame("Close", seq + 3, guid, "0" * 32, token)),
            "token": ask(s, key, frame("Close", seq + 3, guid, inst, "f" * 32)),
            "key": ask(s, f"{base}/1/2", frame("Close", seq + 3, guid, inst, token)),
        }
        want = {"stale": "Stale", "guid": "Guid", "version": "Version", "garbage": "Malformed",
                "instance": "NoInstance", "token": "Forbidden", "key": "Malformed"}
        for k, r in kinds.items():
            assert r["body"]["Error"]["kind"] == want[k], (k, r)
        assert ask(s, key, frame("Close", seq + 4, guid, inst, token))["body"] == "Closed"


def test_json_reals_that_are_not_finite_travel_as_names(server):
    """Finding 8: a dropout (NaN) crosses the bridge in JSON, an infinity is refused
    before the FMU sees it, and no reply carries null."""
    guid, vr = controller_vrs()
    with zenoh.open(client_config(server["endpoint"])) as s:
        base = f"armc/{server['name']}"
        opened = open_none(s, base, guid, vr, name="nan")
        inst, token = opened["instance"], opened["body"]["Opened"]["token"]
        outs = [v for n, v in vr.items() if n.startswith(("tau", "poi_pred", "tip", "track_error"))]
        get = {"real": outs, "integer": [], "boolean": [], "string": []}
        def step(k, poi, seq):
            sets = {"real": [[vr[f"poi[{i}]"], p] for i, p in zip((1, 2, 3), poi)],
                    "integer": [], "boolean": [], "string": []}
            return ask(s, f"{base}/{inst}", frame({"Step": {"sets": sets, "t": k * H, "h": H,
                                                            "get": get}}, seq, guid, inst, token))
        r = step(0, [1.0, 0.0, 0.0], 3)
        assert "Stepped" in r["body"], r
        r = step(1, ["NaN", "NaN", "NaN"], 4)  # a dropout
        vals = r["body"]["Stepped"]["real"]
        assert None not in vals and all(isinstance(v, (float, int, str)) for v in vals)
        assert all(v in ("NaN", "Infinity", "-Infinity") for v in vals if isinstance(v, str))
        bad = step(2, ["Infinity", 0.0, 0.0], 5)
        assert bad["body"]["Error"]["kind"] == "Invalid", bad
        assert "poi[1]" in bad["body"]["Error"]["message"]
        far = step(2, [1e308, 0.0, 0.0], 6)  # outside the declared range
        assert far["body"]["Error"]["kind"] == "Invalid", far
        # Nothing happened: the step at t = 2 h is still the next one.
        assert "Stepped" in step(2, [1.0, 0.0, 0.0], 7)["body"]
        ask(s, f"{base}/{inst}", frame("Close", 8, guid, inst, token))


HOLDER = """
import json, sys, time, zenoh
endpoint, base, frame = sys.argv[1], sys.argv[2], sys.argv[3].encode()
conf = zenoh.Config()
conf.insert_json5("mode", '"client"')
conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
conf.insert_json5("scouting/multicast/enabled", "false")
s = zenoh.open(conf)
r = list(s.get(base + "/open", payload=frame, timeout=5.0))[0]
env = json.loads(bytes(r.ok.payload.to_bytes())[5:])
token = s.liveliness().declare_token(base + "/lease/" + env["instance"] + "/" + env["body"]["Opened"]["lease"])
print(env["instance"], env["body"]["Opened"]["token"], flush=True)
time.sleep(120)
"""


def test_an_instance_of_a_killed_client_is_freed_at_once(server, tmp_path):
    """Finding 3: the client declares a liveliness token for its instance; killed with
    SIGKILL, its session ends and the server frees the instance (within seconds, not
    the 30 s lease this server runs with)."""
    guid, vr = controller_vrs()
    base = f"armc/{server['name']}"
    tau = [vr[f"tau[{i}]"] for i in (1, 2, 3)]
    open_frame = frame({"Open": {
        "name": "doomed", "start_time": 0.0, "stop_time": None,
        "sets": {"real": [[vr["step"], H]], "integer": [], "boolean": [],
                 "string": [[vr["reference"], "none"]]},
        "get": {"real": tau, "integer": [], "boolean": [], "string": []}}}, 1, guid)
    script = tmp_path / "holder.py"
    script.write_text(HOLDER)
    import sys
    proc = subprocess.Popen([sys.executable, str(script), server["endpoint"], base,
                             open_frame.decode()], stdout=subprocess.PIPE, text=True)
    try:
        inst, token = proc.stdout.readline().split()
        with zenoh.open(client_config(server["endpoint"])) as s:
            close = frame("Ping", 2, guid, inst, token)
            assert "Pong" in ask(s, f"{base}/{inst}", close)["body"]  # alive, ours
            proc.kill()
            proc.wait(timeout=10)
            t0 = time.monotonic()
            gone = None
            for k in range(100):  # at most 100 x 0.1 s
                r = ask(s, f"{base}/{inst}", frame("Ping", 3 + k, guid, inst, token))
                if "Error" in r["body"]:
                    gone = r["body"]["Error"]["kind"]
                    break
                time.sleep(0.1)
            assert gone == "NoInstance", gone
            assert time.monotonic() - t0 < 10
    finally:
        proc.kill()


def test_the_readmes_fmpy_recipe_for_the_proxy(server, tmp_path):
    """Finding 9: `fmpy simulate` on the proxy FMU exactly as docs/bridge.md writes it (FMPy
    unpacks binaries/ and resources/ only)."""
    env = dict(os.environ, ARMC_BRIDGE_CONNECT=server["endpoint"], ARMC_BRIDGE_SERVER=server["name"])
    out = tmp_path / "proxy.csv"
    fmpy = ROOT / ".venv" / "bin" / "fmpy"
    r = subprocess.run([str(fmpy), "simulate", str(fmu_file("armc_controller_proxy")),
                        "--stop-time", "0.05", "--output-interval", "0.0005",
                        "--output-file", str(out)],
                       env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    rows = out.read_text().splitlines()
    assert rows[0].startswith('"time"') or rows[0].startswith("time")
    assert len(rows) >= 100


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


def test_the_latency_study_runs_at_once_to_the_same_figures(tmp_path):
    """`armc latency --jobs 2` (jitter and loss seeded) gives every row of `--jobs 1`
    but the measured wall time and round trip."""
    def rows(jobs):
        out = subprocess.run(
            [str(ARMC), "latency", "--json", "--duration", "3", "--warmup", "1", "--delays",
             "0,5", "--jitter", "2", "--loss", "0.05", "--jobs", str(jobs),
             "--out", str(tmp_path / f"j{jobs}")],
            capture_output=True, text=True, timeout=300, check=True).stdout
        return [{k: v for k, v in r.items() if k not in ("wall_s", "rtt")}
                for r in json.loads(out)["rows"]]

    one, two = rows(1), rows(2)
    assert len(one) == 9 and one == two
    assert any(r["lost"] > 0 for r in one if r["run"] == "remote-emulated")


def test_uplink_loss_makes_the_remote_controller_miss_samples(tmp_path):
    """The emulated link loses requests too: the remote controller steps on its
    previous inputs; the count is the asked fraction and the run is no longer the
    local one, while no reply is lost."""
    out = subprocess.run(
        [str(ARMC), "latency", "--json", "--duration", "3", "--warmup", "1", "--delays", "0",
         "--uplink-loss", "0.2", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=300, check=True).stdout
    doc = json.loads(out)
    assert doc["uplink_loss"] == 0.2
    by = {(r["run"], r["compensation"]): r for r in doc["rows"]}
    em, local = by[("remote-emulated", "none")], by[("local", "none")]
    assert em["lost"] == 0 and abs(em["uplink_lost"] / em["steps"] - 0.2) < 0.03, em
    assert em["rms_mm"] != local["rms_mm"]
    assert by[("remote-lockstep", "none")]["rms_mm"] == local["rms_mm"]
    header = (tmp_path / "latency.csv").read_text().splitlines()[0]
    assert "uplink_loss" in header and "uplink_lost" in header


def test_the_router_path_on_loopback(tmp_path):
    """`armc router` with the server and `armc latency` both as its clients: the
    lock-step run through the router is the local one."""
    router_ep = f"tcp/127.0.0.1:{free_port()}"
    procs = []
    try:
        def start(*cmd, ready):
            p = subprocess.Popen([str(ARMC), *cmd], stderr=subprocess.PIPE, text=True)
            procs.append(p)
            wait_ready(p, ready)
        start("router", "--listen", router_ep, "--seconds", "120", ready="routing")
        start("serve", "--name", "routed", "--mode", "client", "--connect", router_ep,
              "--seconds", "120", "--data-dir", str(ROOT / "models"), ready="hosting")
        out = subprocess.run(
            [str(ARMC), "latency", "--json", "--connect", router_ep, "--server", "routed",
             "--duration", "2", "--warmup", "1", "--delays", "0", "--out", str(tmp_path)],
            capture_output=True, text=True, timeout=300)
        assert out.returncode == 0, out.stderr
        rows = {(r["run"], r["compensation"]): r for r in json.loads(out.stdout)["rows"]}
        assert rows[("remote-lockstep", "none")]["rms_mm"] == rows[("local", "none")]["rms_mm"]
    finally:
        for p in procs:
            p.terminate()
            p.wait(timeout=10)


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


@pytest.fixture
def short_lease_server():
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    proc = subprocess.Popen(
        [str(ARMC), "serve", "--name", "brief", "--listen", endpoint, "--seconds", "120",
         "--lease", "2"], stderr=subprocess.PIPE, text=True)
    try:
        wait_ready(proc)
        yield {"endpoint": endpoint, "name": "brief"}
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_no_other_client_can_keep_free_or_probe_an_instance(short_lease_server):
    """A second black-box client: (1) its Forbidden steps renewed the lease of an
    instance it may not touch; (2) declaring and undeclaring the bare lease key freed an
    instance whose owner had not declared its token yet; (3) the reasons of the hosted
    FMU's refusals stayed on the server's stderr; (4) a NoInstance reply did not echo
    the request's instance and sequence number."""
    srv = short_lease_server
    guid, vr = controller_vrs()
    base = f"armc/{srv['name']}"
    with zenoh.open(client_config(srv["endpoint"])) as owner, \
            zenoh.open(client_config(srv["endpoint"])) as other:
        opened = open_none(owner, base, guid, vr, name="victim")
        inst, token = opened["instance"], opened["body"]["Opened"]["token"]
        lease = opened["body"]["Opened"]["lease"]
        assert len(lease) == 32 and lease not in (inst, token)
        key = f"{base}/{inst}"
        step = {"Step": {"sets": {"real": [], "integer": [], "boolean": [], "string": []},
                         "t": 0.0, "h": H, "get": {"real": [], "integer": [], "boolean": [],
                                                   "string": []}}}
        # (2) The bare key and a guessed tag, declared and undeclared by another session.
        for k in (f"{base}/lease/{inst}", f"{base}/lease/{inst}/{'0' * 32}"):
            t = other.liveliness().declare_token(k)
            time.sleep(0.3)
            t.undeclare()
        time.sleep(0.5)
        assert "Stepped" in ask(owner, key, frame(step, 3, guid, inst, token))["body"]
        last = time.monotonic()
        # (1) Forbidden requests every 0.4 s: the 2 s lease still runs out (before,
        # each of them renewed it and the instance lived on).
        for k in range(20):
            r = ask(other, key, frame(step, 4 + k, guid, inst, "f" * 32))
            if r["body"]["Error"]["kind"] == "NoInstance":
                break
            assert r["body"]["Error"]["kind"] == "Forbidden", r
            time.sleep(0.4)
        assert time.monotonic() - last < 4.0, "the other client's requests kept it alive"
        gone = ask(owner, key, frame({"Step": step["Step"] | {"t": H}}, 4, guid, inst, token))
        assert gone["body"]["Error"]["kind"] == "NoInstance", gone
        # (4) ... and that reply says which instance and request it answers.
        assert gone["instance"] == inst and gone["seq"] == 4, gone
        # (3) The FMU's own reason reaches the client.
        bad = ask(owner, f"{base}/open", frame({"Open": {
            "name": "bogus", "start_time": 0.0, "stop_time": None,
            "sets": {"real": [[vr["step"], H]], "integer": [], "boolean": [],
                     "string": [[vr["reference"], "bogus"]]},
            "get": {"real": [], "integer": [], "boolean": [], "string": []}}}, 9, guid))
        assert bad["body"]["Error"]["kind"] == "Fmu", bad
        assert "unknown predictor" in bad["body"]["Error"]["message"], bad


def test_idle_connections_do_not_lock_new_sessions_out(short_lease_server):
    """A black-box client held 100 TCP connections open without a handshake: zenoh's
    default 100 pending handshakes (each held 10 s) then refused every new session."""
    import socket
    port = int(short_lease_server["endpoint"].rsplit(":", 1)[1])
    socks = [socket.create_connection(("127.0.0.1", port), timeout=5) for _ in range(150)]
    try:
        time.sleep(0.5)
        with zenoh.open(client_config(short_lease_server["endpoint"])) as s:
            guid, _ = controller_vrs()
            pong = ask(s, f"armc/{short_lease_server['name']}/ping", frame("Ping", 1, guid))
            assert "Pong" in pong["body"], pong
    finally:
        for x in socks:
            x.close()


def test_the_proxy_refuses_at_the_set_and_a_failed_open_stays_failed(server, tmp_path):
    """A third black-box client: the proxy took out-of-range values and refused them at
    the next step; and after the server refused the Open, a second
    fmi2ExitInitializationMode returned fmi2OK with a remote controller opened on
    defaults (every value set before was gone)."""
    fmu, log, vr = proxy_instance(tmp_path, "strict")
    fmu.instantiate(callbacks=log.callbacks)
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    # (NaN is a dropout on poi, declared so; not on the joint angles.)
    for name, bad in (("poi[1]", 1e300), ("poi[1]", float("inf")), ("q[1]", float("nan"))):
        with pytest.raises(Exception):
            fmu.setReal([vr[name]], [bad])
    assert "poi[1]" in log.text(), log.text()
    with pytest.raises(Exception):
        fmu.setInteger([vr["order"]], [0])
    fmu.setString([vr["reference"]], ["bogus"])
    with pytest.raises(Exception):
        fmu.exitInitializationMode()
    assert "unknown predictor" in log.text(), log.text()
    with pytest.raises(Exception):
        fmu.exitInitializationMode()
    fmu.reset()  # the way back: instantiated again with the start values
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    fmu.terminate()
    fmu.freeInstance()


HOSTILE_RESOURCES = r"""
import os, shutil, sys, zipfile, pathlib
sys.path.insert(0, sys.argv[1])
from conftest import InstanceLog, fmu_file
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave
d = pathlib.Path(sys.argv[2])
zipfile.ZipFile(fmu_file("armc_controller_proxy")).extractall(d)
res = d / "resources"
target = res / sys.argv[3]
target.unlink()
if sys.argv[4] == "fifo":
    os.mkfifo(target)
else:
    os.symlink("/dev/zero", target)
md = read_model_description(str(fmu_file("armc_controller_proxy")))
log = InstanceLog("hostile")
fmu = FMU2Slave(guid=md.guid, unzipDirectory=str(d), modelIdentifier="armc_controller_proxy",
                instanceName="hostile")
try:
    fmu.instantiate(callbacks=log.callbacks)
    print("instantiated")
except Exception:
    print("refused:", log.text())
"""


@pytest.mark.parametrize("name", ["bridge.json", "modelDescription.xml"])
@pytest.mark.parametrize("kind", ["fifo", "zero"])
def test_hostile_resources_are_refused_at_once(tmp_path, name, kind):
    """bridge.json or the description as a FIFO hung fmi2Instantiate; as /dev/zero it
    read without end."""
    script = tmp_path / "hostile.py"
    script.write_text(HOSTILE_RESOURCES)
    r = subprocess.run([sys.executable, str(script), str(ROOT / "tests"), str(tmp_path / "u"),
                        name, kind], capture_output=True, text=True, timeout=60)
    assert "refused:" in r.stdout and "not a regular file" in r.stdout, r.stdout + r.stderr
