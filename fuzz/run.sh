#!/usr/bin/env bash
# Fuzz one target (obj, ply, gltf, handles, keys, model, refine, api) or all of them for SECONDS each, on the stable toolchain:
#   fuzz/run.sh TARGET SECONDS [SEED]
# Prints executions, crashes and hangs per target; crash inputs go to fuzz/crashes/TARGET/, an input that runs over
# 5 s to fuzz/hangs/TARGET/ (and ends the run); exit 1 if any crashed or hung.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ $# -lt 2 ]; then
    echo "usage: fuzz/run.sh obj|ply|gltf|handles|keys|model|refine|api|all SECONDS [SEED]" >&2
    exit 2
fi
cargo build --release -q -p nsdp-fuzz
exec target/release/nsdp-fuzz "$@"
