#!/usr/bin/env bash
# The guide's figures, each by the command its page names (SVG and PNG beside the CSV).
# Run from the repository root after `cargo build --release --features bridge` (the
# latency study is a bridge command); about 15 minutes on 2 cores
# (the latency study alone about 11). The latency study's table in docs/bridge.md adds
# --realtime rows, which the figure does not draw; its emulated rows are reproducible
# to the bit, so the figure is the table's.
set -euo pipefail
cd "$(dirname "$0")/../.."
armc=target/release/armc
out=docs/figures
$armc simulate --reference exact,rls-correlated,rls-independent,fourier-ekf,none \
    --sweep-factor 1,2,4,8,15,20,30,40 --figure8 \
    --sweep-param effort=1e-11,1e-10,1e-9,1e-8,4.5e-8,1e-7 --out "$out" >/dev/null
# Table I last, as the main job writes it (the sweeps above wrote one of their rows).
$armc simulate --out "$out" >/dev/null
phantom=$(mktemp -d)
$armc simulate --data models/phantom_25hz.csv --out "$phantom" >/dev/null
for ext in csv svg png; do cp "$phantom/table1.$ext" "$out/table1_phantom.$ext"; done
rm -r "$phantom"
for n in 1 5 6 7; do $armc figure "$n" --out "$out" >/dev/null; done
$armc adapt --out "$out" >/dev/null
$armc latency --reference rls-correlated --duration 60 --delays 0,2,5,10,15,20,30,50 \
    --out "$out" >/dev/null
