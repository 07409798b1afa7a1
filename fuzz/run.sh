#!/usr/bin/env bash
# Fuzz one parser (obj, ply, gltf, handles, keys, model, refine) or all of them for SECONDS each, on the stable toolchain:
#   fuzz/run.sh TARGET SECONDS [SEED]
# Prints executions and crashes per target; crash inputs go to fuzz/crashes/TARGET/; exit 1 if any crashed.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ $# -lt 2 ]; then
    echo "usage: fuzz/run.sh obj|ply|gltf|handles|keys|model|refine|all SECONDS [SEED]" >&2
    exit 2
fi
cargo build --release -q -p nsdp-fuzz
exec target/release/nsdp-fuzz "$@"
