#!/usr/bin/env bash
# Instructions per robot-tick of one of host-sim's speed benchmark cases, counted by
# callgrind (this machine's wall clock varies by tens of percent from run to run;
# instruction counts do not). One run of the case whose label holds FILTER:
#   scripts/sim-insns.sh                 the 1000-robot circle swap (Q16.16 firmware)
#   scripts/sim-insns.sh "1000, f32"     the same with the f32 firmware
# The count covers building the simulation too (under 1 % for the 1000-robot cases).
set -euo pipefail
cd "$(dirname "$0")/.."
filter=${1:-1000 robots}
command -v valgrind >/dev/null || { echo "valgrind is required" >&2; exit 1; }
bench=$(cargo bench -p host-sim --bench sim_speed --no-run 2>&1 |
  sed -n 's/.*(\(.*sim_speed-[0-9a-f]*\)).*/\1/p' | tail -1)
[ -x "$bench" ] || { echo "could not find the sim_speed binary" >&2; exit 1; }
out=$(mktemp)
line=$(SIM_SPEED_RUNS=1 valgrind --tool=callgrind --callgrind-out-file="$out" "$bench" "$filter" 2>&1 |
  grep -E 'µs per robot-tick|refs:')
rm -f "$out"
robots=$(echo "$line" | sed -n 's/.*robots *\([0-9]*\) *simulated *\([0-9.]*\) s.*/\1 \2/p')
refs=$(echo "$line" | sed -n 's/.*refs: *\([0-9,]*\).*/\1/p' | tr -d ,)
read -r n sim_s <<<"$robots"
awk -v r="$refs" -v n="$n" -v s="$sim_s" 'BEGIN {
  ticks = n * s * 100
  printf "%s: %.0f instructions per robot-tick (%d robots, %.1f s simulated, %d robot-ticks)\n", "'"$filter"'", r / ticks, n, s, ticks }'
