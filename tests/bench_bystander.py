"""A bystander's step round trip while another client sends 10 MB frames to the same
`armc serve` (issue 11, concurrency). Prints p50 / p99 / max of the bystander's steps
alone and under the aggressor. A benchmark, not a test: figures depend on the machine.

    armc serve --name bench --listen tcp/127.0.0.1:7461 --max-frame 16777216 &
    .venv/bin/python tests/bench_bystander.py tcp/127.0.0.1:7461 bench

(--max-frame lets the 10 MB frames reach the server, which decodes and refuses them;
with the default 1 MiB zenoh's transport drops them before the server sees them.)
Speaks protocol 2, and protocol 1 to measure a server from before it.
"""

import json
import sys
import multiprocessing
import time

import numpy as np
import zenoh
from fmpy import read_model_description

from conftest import fmu_file

H = 0.0005


def aggressor(endpoint, key, frame, stop, sent):
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    s = zenoh.open(conf)
    # One encoding, sent again and again: the server decodes all of it every time
    # before it refuses it (protocol 2: Invalid, the seq not used up; protocol 1:
    # Fmu, then Stale), and this process spends no CPU re-encoding.
    payload = b"ARMBJ" + json.dumps(frame).encode()
    while not stop.is_set():
        list(s.get(key, payload=payload, timeout=30.0))
        with sent.get_lock():
            sent.value += 1
    s.close()


def main(endpoint, name, steps=2000, mb=10):
    md = read_model_description(str(fmu_file("armc_controller")))
    guid, vr = md.guid, {v.name: v.valueReference for v in md.modelVariables}
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    s = other = zenoh.open(conf)
    base = f"armc/{name}"

    def ask(key, env, timeout=20.0, session=None):
        r = list((session or s).get(key, payload=b"ARMBJ" + json.dumps(env).encode(),
                                    timeout=timeout))
        return json.loads(bytes(r[0].ok.payload.to_bytes())[5:]) if r else None

    version = 2
    pong = ask(f"{base}/ping", {"version": 3, "guid": guid, "instance": "", "token": "",
                                "seq": 1, "body": "Ping"})
    if "Error" in pong["body"]:
        version = 1

    def env(body, seq, inst, token):
        if version == 1:
            return {"version": 1, "guid": guid, "instance": inst or 0, "seq": seq, "body": body}
        return {"version": 3, "guid": guid, "instance": inst or "", "token": token or "",
                "seq": seq, "body": body}

    tau = [vr[f"tau[{i}]"] for i in (1, 2, 3)]
    empty = {"real": [], "integer": [], "boolean": [], "string": []}

    def open_one(label, session=None):
        r = ask(f"{base}/open", session=session, env=env({"Open": {
            "name": label, "start_time": 0.0, "stop_time": None,
            "sets": {"real": [[vr["step"], H]], "integer": [], "boolean": [],
                     "string": [[vr["reference"], "none"]]},
            "get": dict(empty, real=tau)}}, 1, None, None))
        body = r["body"]["Opened"]
        return r["instance"], (body.get("token") if version == 2 else None)

    inst, token = open_one("bystander")
    big_inst, big_token = open_one("aggressor", other)
    sets = {"real": [[vr[f"poi[{i}]"], 0.0] for i in (1, 2, 3)], "integer": [], "boolean": [],
            "string": []}
    state = {"k": 0, "seq": 2}

    def bystander(n):
        out = []
        for _ in range(n):
            k = state["k"]
            t0 = time.perf_counter()
            r = ask(f"{base}/{inst}", env({"Step": {"sets": sets, "t": k * H, "h": H,
                                                   "get": dict(empty, real=tau)}},
                                          state["seq"], inst, token))
            out.append(time.perf_counter() - t0)
            assert "Stepped" in r["body"], r
            state["k"] += 1
            state["seq"] += 1
        return np.array(out) * 1e6

    # The aggressor is another process (its own session, its own interpreter: no GIL
    # shared with the bystander), sending one pre-encoded frame again and again.
    frame = env({"Step": {"sets": dict(empty, string=[[vr["reference"], "x" * (mb << 20)]]),
                          "t": 0.0, "h": H, "get": empty}}, 2, big_inst, big_token)
    ctx = multiprocessing.get_context("spawn")
    stop, sent = ctx.Event(), ctx.Value("i", 0)
    alone = bystander(steps)
    p = ctx.Process(target=aggressor, args=(endpoint, f"{base}/{big_inst}", frame, stop, sent))
    p.start()
    time.sleep(1.0)
    loaded = bystander(steps)
    stop.set()
    p.join(timeout=60)
    sent = [sent.value]
    print(f"protocol {version}; bystander steps of the controller, {steps} each; "
          f"aggressor frames of {mb} MB: {sent[0]} sent")
    print(f"{'':28} {'p50 us':>9} {'p99 us':>9} {'max us':>10}")
    for label, x in (("alone", alone), ("beside the 10 MB frames", loaded)):
        print(f"{label:28} {np.percentile(x, 50):9.0f} {np.percentile(x, 99):9.0f} "
              f"{x.max():10.0f}")
    s.close()


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
