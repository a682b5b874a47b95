#!/usr/bin/env bash
# Run every fuzz target for SECONDS each (default 30: what CI runs), on the committed
# seeds and the local corpus, with libFuzzer on stable Rust (no sanitizer); print each
# target's executions. Fails on the first crash (its input is left in artifacts/TARGET/).
#   fuzz/campaign.sh [SECONDS] [TARGET...]
set -euo pipefail
cd "$(dirname "$0")"
secs=${1:-30}
shift || true
targets=("$@")
[ ${#targets[@]} -eq 0 ] && targets=(aria_stream radio_frame node scenario)
command -v cargo-fuzz >/dev/null || { echo "cargo-fuzz is required (cargo install cargo-fuzz --locked)" >&2; exit 1; }
total=0
for t in "${targets[@]}"; do
  mkdir -p "corpus/$t"
  log=$(mktemp)
  if ! cargo fuzz run "$t" "corpus/$t" "seeds/$t" --sanitizer none -- \
      -max_total_time="$secs" -print_final_stats=1 >"$log" 2>&1; then
    tail -40 "$log" >&2
    echo "fuzz target $t: crashed (input in fuzz/artifacts/$t/)" >&2
    exit 1
  fi
  runs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
  echo "fuzz target $t: ${runs:-?} executions in ${secs} s, no crash"
  total=$((total + ${runs:-0}))
  rm -f "$log"
done
echo "fuzz: $total executions in all, no crash"
