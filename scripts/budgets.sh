#!/usr/bin/env bash
# Budgets of the board binaries, measured in QEMU: flash (.text + .rodata + .data) and RAM
# (.data + .bss + the stack actually used, by stack painting) of the tick benchmark,
# instructions per control tick (SIP in → commands out) on thumbv7em (f32 Node) and
# thumbv6m (Q16.16 Node), and the panic paths left in the release binary.
#   scripts/budgets.sh          compare with firmware/board-qemu/budgets.txt (fail on growth)
#   scripts/budgets.sh --write  measure and rewrite that file
set -euo pipefail
cd "$(dirname "$0")/.."
bin="$(rustc --print sysroot)/lib/rustlib/$(rustc -vV | sed -n 's/host: //p')/bin"
command -v qemu-system-arm >/dev/null || { echo "qemu-system-arm is required" >&2; exit 1; }
command -v defmt-print >/dev/null || { echo "defmt-print is required (cargo install defmt-print --locked)" >&2; exit 1; }
file=firmware/board-qemu/budgets.txt
tmp=$(mktemp -d)
out="$tmp/budgets.txt"
echo "# measured by scripts/budgets.sh; goals: 32 KiB flash / 8 KiB RAM (M0), <= 8000 insns/tick (M0), <= 3000 (M4F); nav <= 20000 (M4F)" > "$out"
# flash (text + rodata + vector table + boot blocks + data) and static RAM (data + bss) of an ELF.
sizes() {
  "$bin/llvm-size" -A "$1" | awk '
    $1==".text"||$1==".rodata"||$1==".vector_table"||$1==".boot2"||$1==".boot_info"{t+=$2} $1==".data"{d+=$2} $1==".bss"||$1==".uninit"{b+=$2}
    END{print t+d, d+b}'
}
# The count of core::panicking entries linked in an ELF; their callers go to stderr.
panics() {
  echo "panic paths left in $2:" >&2
  scripts/panic-sites.sh "$1" | sed 's/^/  /' >&2
  "$bin/llvm-nm" --defined-only -C "$1" | grep -c ' core::panicking::' || true
}
# Each target with the paper controller (keys "$target ...") and with nav ("$target-nav ...";
# tick_bench built with the board's `nav` feature). Every SIP of the bench carries all 16
# discs, so nav remembers 16 new readings a tick (a simulated robot gets about 5).
for target in thumbv6m-none-eabi thumbv7em-none-eabihf; do
 for ctl in paper nav; do
  key=$target; features=()
  [ "$ctl" = nav ] && { key=$target-nav; features=(--features nav); }
  (cd firmware/board-qemu && cargo build --release -q --bin tick_bench --target "$target" --target-dir target "${features[@]}")
  elf=firmware/board-qemu/target/$target/release/tick_bench
  read -r flash ram <<<"$(sizes "$elf")"
  log="$tmp/$key.log"
  report=$(timeout 120 qemu-system-arm -machine mps2-an386 -nographic -monitor none \
    -semihosting-config enable=on,target=native -serial null -d exec,nochain,in_asm -D "$log" -kernel "$elf" \
    | defmt-print -e "$elf")
  stack=$(sed -n 's/.*stack-used \([0-9]*\).*/\1/p' <<<"$report")
  stack_tick=$(sed -n 's/.*stack-tick \([0-9]*\).*/\1/p' <<<"$report")
  start=$("$bin/llvm-nm" "$elf" | awk '$3=="bench_start"{print $1}')
  stop=$("$bin/llvm-nm" "$elf" | awk '$3=="bench_stop"{print $1}')
  read -r windows lo hi mean <<<"$(python3 scripts/count-insns.py "$log" "$start" "$stop")"
  n_panics=$(panics "$elf" "$key tick_bench")
  {
    echo "$key flash_bytes $flash"
    echo "$key ram_static_bytes $ram"
    echo "$key stack_used_bytes $stack"
    echo "$key stack_tick_bytes $stack_tick"
    echo "$key insns_per_tick_mean $mean"
    echo "$key insns_per_tick_max $hi"
    echo "$key panic_symbols $n_panics"
  } >> "$out"
  rm -f "$log"
 done
done
# The board binaries themselves (release): flash, static RAM, panic entries left.
(cd firmware/board-qemu && cargo build --release -q --bin board-qemu --target-dir target)
# The Pico build needs a fleet key; for a size measurement any throwaway key will do.
if [ -z "${PIONEER_FLEET_KEY_FILE:-}" ]; then
  mkdir -p target
  head -c 32 /dev/urandom > target/throwaway-fleet.key
  export PIONEER_FLEET_KEY_FILE="$PWD/target/throwaway-fleet.key"
fi
(cd firmware/board-pico && cargo build --release -q --target-dir target)
for b in board-qemu:firmware/board-qemu/target/thumbv7em-none-eabihf/release/board-qemu \
         board-pico:firmware/board-pico/target/thumbv6m-none-eabi/release/board-pico; do
  name=${b%%:*}; elf=${b#*:}
  read -r flash ram <<<"$(sizes "$elf")"
  n_panics=$(panics "$elf" "$name")
  {
    echo "$name flash_bytes $flash"
    echo "$name ram_static_bytes $ram"
    echo "$name panic_symbols $n_panics"
  } >> "$out"
done
cat "$out"
if [ "${1:-}" = "--write" ]; then
  cp "$out" "$file"
  echo "wrote $file"
  exit 0
fi
[ -f "$file" ] || { echo "no $file: run scripts/budgets.sh --write" >&2; exit 1; }
# Fail when a figure grows more than 3 % over the committed one.
awk 'NR==FNR { if ($1 !~ /^#/) want[$1" "$2]=$3; next }
     $1 !~ /^#/ { k=$1" "$2; if (!(k in want)) next
                  slack = ($2 == "panic_symbols") ? 0 : want[k] * 0.03 + 16
                  if ($3 > want[k] + slack) { print "over budget: " k " " $3 " > " want[k]; bad=1 } }
     END { exit bad }' "$file" "$out"
echo "within the committed budgets"
