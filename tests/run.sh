#!/usr/bin/env bash
# Every test of armc, from a clean clone: build (release), bundle the FMUs, run the
# Rust tests (release profile, so the dependency tree is built once), then create the
# Python venv with the pinned FMPy, numpy and pytest and run the FMPy suites.
set -euo pipefail
cd "$(dirname "$0")/.."

echo "== build and bundle (release)"
cargo build --release --locked
target/release/armc bundle

echo "== Rust tests (release)"
cargo test --release --locked --workspace

echo "== Python venv (tests/requirements.txt)"
if [ ! -x .venv/bin/python ]; then
    python3 -m venv .venv
fi
.venv/bin/python -m pip install --quiet --disable-pip-version-check -r tests/requirements.txt

echo "== FMPy suites"
.venv/bin/python -m pytest -q tests
