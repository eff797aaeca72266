"""The win64 binaries against the linux64 ones (issue 12).

Every bundled FMU (and the SSP's copies) carries binaries/win64/<id>.dll beside
binaries/linux64/<id>.so. Each win64 binary is run under wine by the project's own
master cross-built for Windows (`armc.exe run-fmu`, the fmi crate as importer) and its
outputs are compared with the linux64 binary's under `armc run-fmu` on the same inputs:
every value within TOLERANCE x the column's scale (max |value|, at least 1), NaN where
NaN, integers equal. The win64 proxy runs under wine against a linux `armc serve` on
127.0.0.1 and must give the linux controller's outputs bit for bit (the values cross
the wire unchanged).

Needs wine and MinGW-w64 (tests/run.sh installs them as root). Without them the module
is skipped with the reason, unless ARMC_NO_SKIP=1 (CI), which makes it fail.
"""

import csv
import math
import os
import re
import shutil
import subprocess
import zipfile

import pytest

from conftest import ARMC, FMI2_FUNCTIONS, FMU_DIR, ROOT, fmu_file, free_port, skip_unless_ci, wait_ready

#: Largest difference allowed, relative to a column's scale. Measured: at most 6e-16
#: (the plant's tip in mm; the two C runtimes' libm differ in the last bit of a few
#: sin/cos), most values identical.
TOLERANCE = 1e-12

TRIPLE = "x86_64-pc-windows-gnu"
MINGW = "x86_64-w64-mingw32-gcc"
FMUS = ["phantom_plant", "armc_controller", "armc_heart", "armc_controller_proxy"]


def _missing():
    missing = [t for t in ("wine", MINGW) if shutil.which(t) is None]
    return f"not installed: {', '.join(missing)} (tests/run.sh installs them as root)" if missing else None


@pytest.fixture(scope="module")
def wine(tmp_path_factory):
    """armc.exe (cross-built) and the ProcessPrng stub in a folder, a wine prefix of
    this run's own; yields a function running armc.exe under wine."""
    why = _missing()
    if why:
        skip_unless_ci(why)
    # `armc bundle` builds armc.exe beside the win64 DLLs (one build, shared deps).
    exe = ROOT / "target" / TRIPLE / "release" / "armc.exe"
    if not exe.exists():
        pytest.fail(f"{exe} is missing: `armc bundle` (win64) builds it")
    base = tmp_path_factory.mktemp("win64")
    shutil.copy(exe, base / "armc.exe")
    subprocess.run(
        [MINGW, "-O2", "-shared", "-o", str(base / "bcryptprimitives.dll"),
         str(ROOT / "tests" / "win64" / "bcryptprimitives.c"), "-ladvapi32"],
        check=True,
    )
    # winedbg disabled: a crash fails the run at once instead of waiting in a debugger.
    env = dict(os.environ, WINEPREFIX=str(base / "prefix"), WINEDEBUG="-all",
               WINEDLLOVERRIDES="mscoree,mshtml=;winedbg.exe=d")

    def run(*args, extra_env=None, timeout=300):
        return subprocess.run(
            ["wine", str(base / "armc.exe"), *map(str, args)],
            env=dict(env, **(extra_env or {})), cwd=base, capture_output=True, text=True,
            timeout=timeout,
        )

    first = run("--version", timeout=180)  # makes the prefix (about 10 s)
    assert first.returncode == 0, first.stderr
    yield run
    subprocess.run(["wineserver", "-k"], env=env, timeout=60)
    shutil.rmtree(base, ignore_errors=True)


def winpath(p):
    """A Linux path as wine's Windows programs see it (drive Z: is /)."""
    return "Z:" + str(p).replace("/", "\\")


def read(path):
    rows = list(csv.reader(open(path)))
    return rows[0], rows[1:]


def compare(lin, win):
    """(values compared, values identical, worst difference / scale, its column);
    asserts the same header and row count and the tolerance."""
    (ha, ra), (hb, rb) = read(lin), read(win)
    assert ha == hb and len(ra) == len(rb) and ra
    scale = [max([1.0] + [abs(float(r[j])) for r in ra if not math.isnan(float(r[j]))])
             for j in range(len(ha))]
    n = same = 0
    worst, where = 0.0, ""
    for a, b in zip(ra, rb):
        for j, (x, y) in enumerate(zip(a, b)):
            n += 1
            if x == y:
                same += 1
                continue
            fx, fy = float(x), float(y)
            assert not (math.isnan(fx) or math.isnan(fy)), f"{ha[j]}: {x} against {y}"
            d = abs(fx - fy) / scale[j]
            if d > worst:
                worst, where = d, ha[j]
    assert worst <= TOLERANCE, f"{where}: {worst:.3g} of its scale, over {TOLERANCE}"
    return n, same, worst, where


def linux_run(fmu, out, *args, env=None):
    r = subprocess.run([str(ARMC), "run-fmu", str(fmu), "--out", str(out), *map(str, args)],
                       capture_output=True, text=True, timeout=300, env=env)
    assert r.returncode == 0, r.stderr
    return out


def wine_run(wine, fmu, out, *args, extra_env=None):
    r = wine("run-fmu", winpath(fmu), "--out", winpath(out), *map(str, args), extra_env=extra_env)
    assert r.returncode == 0, r.stderr
    # A crash after the last row (a library unloaded under its own threads) is a
    # failure too, though the outputs were written.
    assert "Unhandled" not in r.stderr, r.stderr
    return out


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """The plant driven by smooth torques (2 s), and the controller's inputs: the heart
    FMU's POI (the default record) with that plant's joints (6 s)."""
    d = tmp_path_factory.mktemp("win64-inputs")
    tau = d / "tau.csv"
    with open(tau, "w") as f:
        f.write("time,tau[1],tau[2],tau[3]\n")
        for k in range(4000):
            t = k * 0.0005
            f.write(f"{t!r},{0.05 * math.sin(2 * math.pi * 1.3 * t)!r},"
                    f"{0.2 + 0.05 * math.sin(2 * math.pi * 0.7 * t)!r},"
                    f"{0.1 * math.cos(2 * math.pi * 2.1 * t)!r}\n")
    plant = linux_run(fmu_file("phantom_plant"), d / "plant.csv", "--input", tau, "--stop-time", 2)
    heart = linux_run(fmu_file("armc_heart"), d / "heart.csv", "--stop-time", 6)
    (hh, hr), (ph, pr) = read(heart), read(plant)
    ctrl = d / "controller.csv"
    with open(ctrl, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["time"] + [f"poi[{i}]" for i in (1, 2, 3)] + [f"q[{i}]" for i in (1, 2, 3)]
                   + [f"qd[{i}]" for i in (1, 2, 3)])
        for k, r in enumerate(hr):
            p = pr[min(k, len(pr) - 1)]
            w.writerow([r[0]] + [r[hh.index(f"poi[{i}]")] for i in (1, 2, 3)]
                       + [p[ph.index(f"q_enc[{i}]")] for i in (1, 2, 3)]
                       + [p[ph.index(f"qd[{i}]")] for i in (1, 2, 3)])
    return {"tau": tau, "controller": ctrl, "dir": d}


def test_every_bundled_fmu_and_the_ssp_carry_win64_beside_linux64():
    why = _missing()
    if why:  # without MinGW-w64 `armc bundle` makes linux64 only
        skip_unless_ci(why)
    for id in FMUS:
        names = zipfile.ZipFile(fmu_file(id)).namelist()
        assert f"binaries/linux64/{id}.so" in names, id
        assert f"binaries/win64/{id}.dll" in names, id
        dll = zipfile.ZipFile(fmu_file(id)).read(f"binaries/win64/{id}.dll")
        assert dll[:2] == b"MZ", f"{id}.dll is not a PE file"
    with zipfile.ZipFile(FMU_DIR / "armc_loop.ssp") as ssp:
        for entry in ssp.namelist():
            if entry.endswith(".fmu"):
                id = entry.rsplit("/", 1)[-1][:-4]
                inner = zipfile.ZipFile(ssp.open(entry)).namelist()
                assert f"binaries/win64/{id}.dll" in inner, entry


#: What a win64 binary may import: Windows' own libraries and its C runtime (msvcrt),
#: no MinGW runtime (libgcc_s_seh-1.dll, libwinpthread-1.dll) a user would lack.
SYSTEM_DLLS = {"kernel32.dll", "ntdll.dll", "msvcrt.dll", "userenv.dll", "ws2_32.dll",
               "advapi32.dll", "bcrypt.dll", "bcryptprimitives.dll", "combase.dll",
               "iphlpapi.dll", "shell32.dll", "ole32.dll", "api-ms-win-core-synch-l1-2-0.dll"}


@pytest.mark.parametrize("id", FMUS)
def test_a_win64_binary_exports_fmi2_and_needs_only_windows_own_dlls(tmp_path, id):
    objdump = shutil.which("x86_64-w64-mingw32-objdump")
    if objdump is None:
        skip_unless_ci("x86_64-w64-mingw32-objdump is not installed")
    dll = tmp_path / f"{id}.dll"
    dll.write_bytes(zipfile.ZipFile(fmu_file(id)).read(f"binaries/win64/{id}.dll"))
    text = subprocess.run([objdump, "-p", str(dll)], capture_output=True, text=True,
                          check=True).stdout
    imports = {line.split("DLL Name:")[1].strip().lower() for line in text.splitlines()
               if "DLL Name:" in line}
    assert imports and imports <= SYSTEM_DLLS, imports - SYSTEM_DLLS
    for name in FMI2_FUNCTIONS:
        assert re.search(rf"\]\s+{name}$", text, re.M), f"{id}.dll does not export {name}"


@pytest.mark.parametrize("id,input,stop", [("phantom_plant", "tau", 2),
                                           ("armc_controller", "controller", 6),
                                           ("armc_heart", None, 6)])
def test_the_win64_binary_under_wine_gives_the_linux64_outputs(wine, inputs, tmp_path, id, input, stop):
    given = ["--input", inputs[input]] if input else []
    lin = linux_run(fmu_file(id), tmp_path / "linux64.csv", *given, "--stop-time", stop)
    given = ["--input", winpath(inputs[input])] if input else []
    win = wine_run(wine, fmu_file(id), tmp_path / "win64.csv", *given, "--stop-time", stop)
    n, same, worst, where = compare(lin, win)
    print(f"{id}: {n} values, {same} identical, worst {worst:.2g} of scale ({where or '-'})")
    assert n > 10_000


def test_the_win64_proxy_under_wine_gives_the_linux_controllers_outputs(wine, inputs, tmp_path):
    """The proxy DLL under wine, its instance on a linux `armc serve` (127.0.0.1): the
    controller's outputs bit for bit, and the proxy's own outputs after them."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen(
        [str(ARMC), "serve", "--name", "win64", "--listen", endpoint, "--seconds", "300"],
        stderr=subprocess.PIPE, text=True,
    )
    try:
        wait_ready(proc)
        env = {"ARMC_BRIDGE_CONNECT": endpoint, "ARMC_BRIDGE_SERVER": "win64"}
        # Three runs: before the proxy pinned its DLL, unloading it under zenoh's
        # threads crashed wine's armc.exe at exit now and then (2 of 14 runs seen).
        for run in range(3):
            win = wine_run(wine, fmu_file("armc_controller_proxy"), tmp_path / f"proxy{run}.csv",
                           "--input", winpath(inputs["controller"]), "--stop-time", "2",
                           extra_env=env)
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    lin = linux_run(fmu_file("armc_controller"), tmp_path / "controller.csv",
                    "--input", inputs["controller"], "--stop-time", "2")
    (ha, ra), (hb, rb) = read(lin), read(win)
    assert hb[: len(ha)] == ha and len(hb) > len(ha) and len(ra) == len(rb) == 4001
    assert all(b[: len(ha)] == a for a, b in zip(ra, rb))
    assert all(h.startswith("bridge.") for h in hb[len(ha):]), hb[len(ha):]
