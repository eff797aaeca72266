"""The controller on another host: start `armc serve` (here on 127.0.0.1), then drive
the controller's proxy FMU from FMPy as if it were the controller itself. Each
fmi2DoStep is one request over Eclipse Zenoh; in lock-step (the default) the outputs
are the local controller's, bit for bit.

    .venv/bin/python examples/proxy_against_serve.py --seconds 0.5

On two hosts: `armc serve --name lab --listen tcp/0.0.0.0:7447` on one, and on the
other ARMC_BRIDGE_CONNECT=tcp/<host>:7447 ARMC_BRIDGE_SERVER=lab before loading the
proxy (docs/bridge.md).
"""

import argparse
import os
import socket
import subprocess
import time
from pathlib import Path

import numpy as np
from fmpy import simulate_fmu

ROOT = Path(__file__).resolve().parents[1]
ARMC = ROOT / "target" / "release" / "armc"
FMU_DIR = ROOT / "target" / "fmu"


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(name):
    """`armc serve` on a free loopback port; returns (process, endpoint) once it serves."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen([str(ARMC), "serve", "--name", name, "--listen", endpoint,
                             "--seconds", "300"], stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:  # bounded: the banner comes within seconds
        line = proc.stderr.readline()
        if "hosting" in line:
            return proc, endpoint
        if not line and proc.poll() is not None:
            break
    proc.kill()
    raise RuntimeError("armc serve did not start")


def controller_outputs(fmu, seconds):
    """The controller's torques over `seconds`: the POI held still at (1, 2, 3) mm, the
    arm at q = 0 at rest, no further points (aux NaN: missing)."""
    names = (["poi[1]", "poi[2]", "poi[3]"] + [f"{b}[{i}]" for b in ("q", "qd") for i in (1, 2, 3)]
             + [f"aux[{i}]" for i in range(1, 17)])
    row = [1.0, 2.0, 3.0] + [0.0] * 6 + [float("nan")] * 16
    inputs = np.array([(0.0, *row), (seconds, *row)],
                      dtype=[("time", float)] + [(n, float) for n in names])
    r = simulate_fmu(str(fmu), stop_time=seconds, step_size=0.0005, output_interval=0.0005,
                     input=inputs, output=["tau[1]", "tau[2]", "tau[3]"])
    return np.stack([r[f"tau[{i}]"] for i in (1, 2, 3)], -1)


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=0.5)
    a = p.parse_args()
    proc, endpoint = start_server("example")
    try:
        os.environ["ARMC_BRIDGE_CONNECT"] = endpoint
        os.environ["ARMC_BRIDGE_SERVER"] = "example"
        remote = controller_outputs(FMU_DIR / "armc_controller_proxy.fmu", a.seconds)
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    local = controller_outputs(FMU_DIR / "armc_controller.fmu", a.seconds)
    same = np.array_equal(remote, local)
    print(f"{len(remote)} steps over {endpoint}: remote torques "
          f"{'equal the local ones bit for bit' if same else 'DIFFER from the local ones'}")
    raise SystemExit(0 if same else 1)
