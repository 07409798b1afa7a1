#!/usr/bin/env bash
# Issue-5 measurement: workload, criterion benches, then tools/bench_vs_torch.py, with the background
# training job (tools/train.py) paused for the timed part and always resumed (trap). Run it with nice -n 10
# on the shared machine; machine.txt records the load before and after.
#   benches/measure.sh [OUT_DIR]      (default target/bench-results/<short HEAD>)
set -euo pipefail
cd "$(dirname "$0")/.."
head=$(git rev-parse --short HEAD)
out=${1:-target/bench-results/$head}
mkdir -p "$out"
[ -f target/bench-workload/workload.json ] || python3 tools/make_bench_workload.py
cargo build --release --bin nsdp
cargo bench --no-run

pids=$(pgrep -f tools/train.py || true)
resume() { [ -n "$pids" ] && kill -CONT $pids 2>/dev/null; true; }
trap resume EXIT
trap 'resume; exit 130' INT TERM
[ -n "$pids" ] && kill -STOP $pids
# Instantaneous CPU use (top's second frame), not ps's lifetime averages.
snapshot() { date -u; top -bn2 -d1 -o %CPU | awk '/^top -/{n++} n==2 && c++<14'; }
{ echo "HEAD $head ($(git log -1 --format=%cd --date=iso)); uncommitted in crates/ src/:"; git status --short crates src; lscpu | grep -E 'Model name|^CPU\(s\)|Thread|Core'; snapshot; } \
    > "$out/machine.txt"
cargo bench --bench decoder --bench encoder --bench deform 2>&1 | tee "$out/criterion.txt"
python3 tools/bench_vs_torch.py --json "$out/bench_vs_torch.json" 2>&1 | tee "$out/bench_vs_torch.txt"
snapshot >> "$out/machine.txt"
