#!/usr/bin/env bash
# A profile-guided (PGO) build of the simulator: build it instrumented, run a training set,
# merge the profiles with the toolchain's llvm-profdata (rust-toolchain.toml's llvm-tools),
# and build it again with them. The same code, laid out and inlined for the paths a run
# takes: about 7 % fewer instructions and 5 % less wall time for the 1000-robot swap.
#   scripts/pgo.sh          target/pgo/release/host-sim, trained on `host-sim run` of the
#                           1000-robot swap's first 10 s, case 3 and a random room
#   scripts/pgo.sh bench    the speed bench the same way, trained on its own cases, then
#                           run: the figures a PGO build gives (pass a filter to pick cases)
set -euo pipefail
cd "$(dirname "$0")/.."
mode=${1:-bin}
[ $# -gt 0 ] && shift
host=$(rustc -vV | sed -n 's/host: //p')
profdata="$(rustc --print sysroot)/lib/rustlib/$host/bin/llvm-profdata"
[ -x "$profdata" ] || { echo "llvm-profdata not found: rustup component add llvm-tools" >&2; exit 1; }
work=target/pgo-data
rm -rf "$work" && mkdir -p "$work/raw"
raw=$(cd "$work/raw" && pwd)
case "$mode" in
bin)
  RUSTFLAGS="-Cprofile-generate=$raw" cargo build --release -q -p host-sim --target-dir target/pgo-gen
  gen=target/pgo-gen/release/host-sim
  "$gen" gen circle 1000 | sed 's/^time_limit_s = .*/time_limit_s = 10/' >"$work/circle1000.toml"
  "$gen" gen room 12 --seed 1 >"$work/room.toml"
  for s in "$work/circle1000.toml" case3 "$work/room.toml"; do
    "$gen" run "$s" --out "$work/out" >/dev/null 2>&1 || true # (a failed run trains too)
  done
  "$profdata" merge -o "$work/merged.profdata" "$raw"
  RUSTFLAGS="-Cprofile-use=$(pwd)/$work/merged.profdata" cargo build --release -q -p host-sim --target-dir target/pgo
  echo "built target/pgo/release/host-sim"
  ;;
bench)
  bin_of() { sed -n 's/.*(\(.*sim_speed-[0-9a-f]*\)).*/\1/p' | tail -1; }
  gen=$(RUSTFLAGS="-Cprofile-generate=$raw" cargo bench -p host-sim --bench sim_speed --no-run --target-dir target/pgo-gen 2>&1 | bin_of)
  SIM_SPEED_RUNS=1 "$gen" "1000 robots" "1000, f32" "case3" "100 robots" >/dev/null
  "$profdata" merge -o "$work/merged.profdata" "$raw"
  use=$(RUSTFLAGS="-Cprofile-use=$(pwd)/$work/merged.profdata" cargo bench -p host-sim --bench sim_speed --no-run --target-dir target/pgo 2>&1 | bin_of)
  "$use" "$@"
  ;;
*)
  echo "usage: scripts/pgo.sh [bin | bench [FILTER...]]" >&2
  exit 2
  ;;
esac
