#!/usr/bin/env bash
# Issue-5 measurement: workload, criterion benches, then tools/bench_vs_torch.py, with the background
# training job (tools/train.py) paused for the whole timed part and always resumed (trap).
#   nice -n 10 benches/measure.sh [OUT_DIR]      (default target/bench-results/<short HEAD>)
# The pause is re-asserted every second (something else may resume the job meanwhile; each time that happens
# is logged to training.log). machine.txt records HEAD, uncommitted engine files and top before and after.
# Note: the kernel groups processes by session (autogroup), so nice alone does not keep other sessions' work
# off the cores; bench_vs_torch prints how many cores other processes used during its runs.
set -euo pipefail
cd "$(dirname "$0")/.."
head=$(git rev-parse --short HEAD)
out=${1:-target/bench-results/$head}
mkdir -p "$out"
[ -f target/bench-workload/workload.json ] || python3 tools/make_bench_workload.py
cargo build --release --bin nsdp
# Build once, then run the bench executables themselves: no rebuild while the training job is paused.
mapfile -t benches < <(cargo bench --no-run --bench decoder --bench encoder --bench deform --message-format=json \
    | python3 -c 'import json,sys
for line in sys.stdin:
    m = json.loads(line)
    if m.get("reason") == "compiler-artifact" and m.get("executable") and "bench" in m["target"]["kind"]:
        print(m["executable"])')

training='^[^ ]*python[0-9.]* tools/train\.py'
keep_paused() {
    while true; do
        for p in $(pgrep -f "$training"); do
            if [ "$(cut -d' ' -f3 "/proc/$p/stat" 2>/dev/null)" != T ]; then
                echo "$(date -u +%T) stopping $p" >> "$out/training.log"
                kill -STOP "$p" 2>/dev/null || true
            fi
        done
        sleep 1
    done
}
: > "$out/training.log"
keep_paused &
watchdog=$!
resume() {
    kill "$watchdog" 2>/dev/null || true
    wait "$watchdog" 2>/dev/null || true
    for p in $(pgrep -f "$training"); do kill -CONT "$p" 2>/dev/null || true; done
}
trap resume EXIT
trap 'resume; exit 130' INT TERM
sleep 2

# Instantaneous CPU use (top's second frame), not ps's lifetime averages.
snapshot() { date -u; top -bn2 -d1 -o %CPU | awk '/^top -/{n++} n==2 && c++<14'; }
{ echo "HEAD $head ($(git log -1 --format=%cd --date=iso)); uncommitted in crates/ src/:"; git status --short crates src
  lscpu | grep -E 'Model name|^CPU\(s\)|Thread|Core'; snapshot; } > "$out/machine.txt"
echo "criterion from $(date -u +%T)" >> "$out/machine.txt"
for b in "${benches[@]}"; do "$b" --bench; done 2>&1 | tee "$out/criterion.txt"
echo "bench_vs_torch from $(date -u +%T)" >> "$out/machine.txt"
python3 tools/bench_vs_torch.py --json "$out/bench_vs_torch.json" 2>&1 | tee "$out/bench_vs_torch.txt"
# Medians (with % of the peak measured by bench_vs_torch) and the issue-5 targets.
python3 benches/criterion_medians.py --targets "$out/bench_vs_torch.json" | tee "$out/criterion_medians.md"
snapshot >> "$out/machine.txt"
