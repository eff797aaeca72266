"""Issue 12, leave nothing behind: every armc command unpacks its FMUs into a scratch
directory of its own (under TMPDIR) and removes it when it ends: on success, on error,
on SIGTERM and on Ctrl-C (SIGINT). Each run here gets a TMPDIR of its own, which must be
empty afterwards."""

import os
import signal
import subprocess

import pytest

from conftest import ARMC, ROOT, free_port, wait_ready


def run(tmp, *args, check=True):
    env = dict(os.environ, TMPDIR=str(tmp))
    return subprocess.run([str(ARMC), *map(str, args)], env=env, capture_output=True,
                          text=True, check=check, timeout=300, cwd=ROOT)


def left(tmp):
    return sorted(p.name for p in tmp.rglob("*"))


@pytest.mark.parametrize("args", [
    ("plant-sim", "--duration", "0.5"),
    ("simulate", "--duration", "2", "--warmup", "1", "--reference", "exact,none", "--out", "OUT"),
    ("latency", "--duration", "2", "--warmup", "1", "--delays", "0", "--out", "OUT"),
])
def test_a_command_leaves_nothing_in_the_temp_directory(tmp_path, args):
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    args = [str(tmp_path / "out") if a == "OUT" else a for a in args]
    run(tmp, *args)
    assert left(tmp) == []


def test_nor_on_error(tmp_path):
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    # Fails after both FMUs are loaded: the controller has no such parameter.
    r = run(tmp, "simulate", "--duration", "1", "--warmup", "0.5", "--param", "no_such=1",
            "--out", tmp_path / "out", check=False)
    assert r.returncode != 0 and "no_such" in r.stderr
    assert left(tmp) == []


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_nor_when_a_server_is_stopped_by_a_signal(tmp_path, sig):
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = dict(os.environ, TMPDIR=str(tmp))
    p = subprocess.Popen([str(ARMC), "serve", "--name", "scratch", "--listen",
                          f"tcp/127.0.0.1:{free_port()}", "--seconds", "60"],
                         env=env, stderr=subprocess.PIPE, text=True)
    try:
        wait_ready(p)
        assert any(n.startswith("fmi-rs") for n in left(tmp))  # the FMU is unpacked there
        p.send_signal(sig)
        p.wait(timeout=20)
    finally:
        p.kill()
    assert left(tmp) == []
