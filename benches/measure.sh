#!/usr/bin/env bash
# Issue-5 measurement: workload, criterion benches, then tools/bench_vs_torch.py, with the background
# training job (tools/train.py) paused for the timed part and always resumed (trap).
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
trap resume EXIT INT TERM
[ -n "$pids" ] && kill -STOP $pids
{ echo "HEAD $head ($(git log -1 --format=%cd --date=iso))"; date -u; uptime; lscpu | grep -E 'Model name|^CPU\(s\)|Thread|Core'; } \
    > "$out/machine.txt"
cargo bench --bench decoder --bench encoder --bench deform 2>&1 | tee "$out/criterion.txt"
python3 tools/bench_vs_torch.py --json "$out/bench_vs_torch.json" 2>&1 | tee "$out/bench_vs_torch.txt"
uptime >> "$out/machine.txt"
