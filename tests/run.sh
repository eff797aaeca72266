#!/usr/bin/env bash
# Every test of armc, from a clean clone: build (release), bundle the FMUs, run the
# Rust tests (release profile, so the dependency tree is built once), then create the
# Python venv with the pinned FMPy, numpy and pytest and run the FMPy suites.
set -euo pipefail
cd "$(dirname "$0")/.."

# The whole run uses a temp directory of its own, so that what it leaves there can be
# counted: no FMU unpacked by the fmi crate (fmi-rs*) may remain (issue 12).
scratch=$(mktemp -d "${TMPDIR:-/tmp}/armc-tests.XXXXXX")
export TMPDIR="$scratch"

# Each stage says how long the run has taken so far: where the time goes.
t0=$(date +%s)
stage() { echo "== $1 ($(( $(date +%s) - t0 )) s so far)"; }

stage "win64 toolchain"
# armc bundle cross-builds the win64 FMU binaries with MinGW-w64 (and installs Rust's
# x86_64-pc-windows-gnu standard library with rustup); tests/test_win64.py runs them
# under wine.
if ! command -v x86_64-w64-mingw32-gcc >/dev/null || ! command -v wine >/dev/null; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
        echo "installing the Debian packages gcc-mingw-w64-x86-64, wine and wine64: the FMUs' win64 binaries are cross-built with MinGW-w64 and tested under wine"
        DEBIAN_FRONTEND=noninteractive apt-get update -qq
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
            gcc-mingw-w64-x86-64 wine wine64 >/dev/null
    else
        echo "no MinGW-w64 or wine here (as root: apt-get install gcc-mingw-w64-x86-64 wine wine64): the FMUs carry linux64 only and tests/test_win64.py is skipped"
    fi
fi

stage "build and bundle (release)"
# The whole workspace in one invocation, armc with its bridge commands (serve, router,
# latency: the tests use them): armc, the FMU libraries and the proxy share one feature
# set, so the bundle's own cargo build (the same packages and features) finds them built.
cargo build --release --locked --workspace --features armc/bridge
target/release/armc bundle

stage "Rust tests (release)"
cargo test --release --locked --workspace --features armc/bridge

stage "Python venv (tests/requirements.txt)"
if [ ! -x .venv/bin/python ]; then
    if ! python3 -c "import venv, ensurepip" >/dev/null 2>&1; then
        if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
            echo "installing the Debian package python3-venv: the FMPy suites run in a venv (.venv) and this python3 cannot make one"
            DEBIAN_FRONTEND=noninteractive apt-get update -qq
            DEBIAN_FRONTEND=noninteractive apt-get install -y -qq python3-venv >/dev/null
        else
            echo "python3 cannot make a venv: install python3-venv (Debian, as root) and run again" >&2
            exit 1
        fi
    fi
    python3 -m venv .venv
fi
.venv/bin/python -m pip install --quiet --disable-pip-version-check -r tests/requirements.txt

stage "FMPy suites"
# Two processes, each a whole file at a time (module fixtures run once): the suites are
# mostly closed loops and predictor runs, one core each.
.venv/bin/python -m pytest -q -n 2 --dist loadfile tests

left=$(find "$scratch" -name 'fmi-rs*' -prune | wc -l)
if [ "$left" -ne 0 ]; then
    echo "the test run left $left extracted FMU directories (fmi-rs*) in $scratch:" >&2
    find "$scratch" -name 'fmi-rs*' -prune >&2
    exit 1
fi
rm -rf "$scratch"
stage "nothing left in the temp directory"
