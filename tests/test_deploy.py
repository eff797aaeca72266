"""Deployment across a real network stack: the server and the plant side in two
network namespaces joined by a veth pair with their own addresses, made (and removed)
by this test. Skipped, with the reason, where namespaces cannot be created (failed
instead under ARMC_NO_SKIP=1, as in CI)."""

import json
import os
import shutil
import subprocess

import pytest

from conftest import ARMC, ROOT, skip_unless_ci, wait_ready

SUFFIX = f"{os.getpid() % 100000}"
NS_SRV, NS_CLI = f"armc_srv_{SUFFIX}", f"armc_cli_{SUFFIX}"
NET = f"10.{200 + os.getpid() % 50}.{os.getpid() % 250}"
SRV_IP, CLI_IP = f"{NET}.1", f"{NET}.2"


def sh(*cmd):
    return subprocess.run(list(cmd), capture_output=True, text=True)


@pytest.fixture(scope="module")
def namespaces():
    if shutil.which("ip") is None:
        skip_unless_ci("no `ip` command (iproute2)")
    probe = sh("ip", "netns", "add", NS_SRV)
    if probe.returncode != 0:
        skip_unless_ci(f"cannot create network namespaces here: {probe.stderr.strip()}")
    try:
        steps = [
            ("ip", "netns", "add", NS_CLI),
            ("ip", "link", "add", f"vs{SUFFIX}", "type", "veth", "peer", "name", f"vc{SUFFIX}"),
            ("ip", "link", "set", f"vs{SUFFIX}", "netns", NS_SRV),
            ("ip", "link", "set", f"vc{SUFFIX}", "netns", NS_CLI),
            ("ip", "-n", NS_SRV, "addr", "add", f"{SRV_IP}/24", "dev", f"vs{SUFFIX}"),
            ("ip", "-n", NS_CLI, "addr", "add", f"{CLI_IP}/24", "dev", f"vc{SUFFIX}"),
            ("ip", "-n", NS_SRV, "link", "set", f"vs{SUFFIX}", "up"),
            ("ip", "-n", NS_CLI, "link", "set", f"vc{SUFFIX}", "up"),
            ("ip", "-n", NS_SRV, "link", "set", "lo", "up"),
            ("ip", "-n", NS_CLI, "link", "set", "lo", "up"),
        ]
        for s in steps:
            r = sh(*s)
            if r.returncode != 0:
                skip_unless_ci(f"cannot set up the veth link ({' '.join(s)}): {r.stderr.strip()}")
        yield
    finally:
        sh("ip", "netns", "del", NS_CLI)
        sh("ip", "netns", "del", NS_SRV)


def test_the_controller_runs_across_namespaces_as_it_runs_locally(namespaces, tmp_path):
    endpoint = f"tcp/{SRV_IP}:7447"
    srv = subprocess.Popen(
        ["ip", "netns", "exec", NS_SRV, str(ARMC), "serve", "--name", "deploy",
         "--listen", endpoint, "--seconds", "120", "--data-dir", str(ROOT / "models")],
        stderr=subprocess.PIPE, text=True,
    )
    try:
        wait_ready(srv)
        # The plant side, in the other namespace, reaches the server only over the veth.
        out = subprocess.run(
            ["ip", "netns", "exec", NS_CLI, str(ARMC), "latency", "--json", "--connect", endpoint,
             "--server", "deploy", "--duration", "3", "--warmup", "1", "--delays", "0",
             "--out", str(tmp_path)],
            capture_output=True, text=True, timeout=300,
        )
        assert out.returncode == 0, out.stderr
        rows = {(r["run"], r["compensation"]): r for r in json.loads(out.stdout)["rows"]}
        local = rows[("local", "none")]
        remote = rows[("remote-lockstep", "none")]
        assert remote["rms_mm"] == local["rms_mm"]  # lock-step across the link: bit for bit
        assert remote["steps"] == 6000 and remote["held"] == 0 and remote["lost"] == 0
    finally:
        srv.terminate()
        srv.wait(timeout=10)


def test_a_secure_server_across_namespaces(namespaces, tmp_path):
    """`armc serve --secure DIR` in one namespace: the plant side with the right
    credentials (`armc latency --secure DIR`) runs lock-step bit for bit; with wrong
    credentials, or none, it gets nothing and fails."""
    endpoint = f"tcp/{SRV_IP}:7448"
    lab, stranger = tmp_path / "lab", tmp_path / "stranger"
    lab.mkdir()
    stranger.mkdir()
    (lab / "users.txt").write_text("plant-side:correct-horse\n")
    (lab / "client.txt").write_text("plant-side:correct-horse\n")
    (stranger / "client.txt").write_text("plant-side:wrong\n")
    srv = subprocess.Popen(
        ["ip", "netns", "exec", NS_SRV, str(ARMC), "serve", "--name", "secure",
         "--listen", endpoint, "--seconds", "120", "--data-dir", str(ROOT / "models"),
         "--secure", str(lab)],
        stderr=subprocess.PIPE, text=True,
    )
    try:
        wait_ready(srv)

        def latency(*extra):
            return subprocess.run(
                ["ip", "netns", "exec", NS_CLI, str(ARMC), "latency", "--json", "--connect",
                 endpoint, "--server", "secure", "--duration", "2", "--warmup", "1",
                 "--delays", "0", "--out", str(tmp_path), *extra],
                capture_output=True, text=True, timeout=300)
        ok = latency("--secure", str(lab))
        assert ok.returncode == 0, ok.stderr
        rows = {(r["run"], r["compensation"]): r for r in json.loads(ok.stdout)["rows"]}
        assert rows[("remote-lockstep", "none")]["rms_mm"] == rows[("local", "none")]["rms_mm"]
        for extra in (("--secure", str(stranger)), ()):
            bad = latency(*extra)
            assert bad.returncode != 0, extra
    finally:
        srv.terminate()
        srv.wait(timeout=10)


def test_the_router_path_across_namespaces(namespaces, tmp_path):
    """`armc router` (zenoh's router mode, in-process) in the server's namespace; the
    server and the plant side are both its clients; lock-step bit for bit."""
    router_ep = f"tcp/{SRV_IP}:7449"
    procs = []
    try:
        def start(*cmd, ready):
            p = subprocess.Popen(["ip", "netns", "exec", NS_SRV, str(ARMC), *cmd],
                                 stderr=subprocess.PIPE, text=True)
            procs.append(p)
            wait_ready(p, ready)
        start("router", "--listen", router_ep, "--seconds", "120", ready="routing")
        start("serve", "--name", "routed", "--mode", "client", "--connect", router_ep,
              "--seconds", "120", "--data-dir", str(ROOT / "models"), ready="hosting")
        out = subprocess.run(
            ["ip", "netns", "exec", NS_CLI, str(ARMC), "latency", "--json", "--connect",
             router_ep, "--server", "routed", "--duration", "2", "--warmup", "1",
             "--delays", "0", "--out", str(tmp_path)],
            capture_output=True, text=True, timeout=300)
        assert out.returncode == 0, out.stderr
        rows = {(r["run"], r["compensation"]): r for r in json.loads(out.stdout)["rows"]}
        assert rows[("remote-lockstep", "none")]["rms_mm"] == rows[("local", "none")]["rms_mm"]
        assert rows[("remote-lockstep", "none")]["lost"] == 0
    finally:
        for p in procs:
            p.terminate()
            p.wait(timeout=10)
