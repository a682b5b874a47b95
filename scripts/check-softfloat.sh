#!/usr/bin/env bash
# Is any soft-float routine (__aeabi_f*, __aeabi_d*, __*sf*/__*df* helpers) reachable from
# the fixed-point avoidance + P path on a Cortex-M0? Builds firmware/fixcheck as a
# thumbv6m static library, links it with section garbage collection from `fixed_tick`
# (so only what that function can reach survives), and lists the float routines left.
# Also reports any panic path left in it. Exits 1 if a float routine is reachable.
set -euo pipefail
cd "$(dirname "$0")/.."
target=thumbv6m-none-eabi
sysroot=$(rustc --print sysroot)
bin="$sysroot/lib/rustlib/$(rustc -vV | sed -n 's/host: //p')/bin"
lld="$bin/rust-lld"
nm="$bin/llvm-nm"
[ -x "$lld" ] || { echo "rust-lld not found at $lld" >&2; exit 1; }
[ -x "$nm" ] || { echo "llvm-nm not found (rustup component add llvm-tools)" >&2; exit 1; }
(cd firmware/fixcheck && cargo build --release --target "$target" --target-dir target -q)
lib=firmware/fixcheck/target/$target/release/libfixcheck.a
out=$(mktemp -d)
"$lld" -flavor gnu --gc-sections --entry=fixed_tick -u fixed_tick -o "$out/fixed.elf" "$lib"
size_text=$("$bin/llvm-size" "$out/fixed.elf" | awk 'NR==2{print $1}')
floats=$("$nm" --defined-only "$out/fixed.elf" | awk '{print $3}' | grep -E '^__aeabi_[fd]|^__(add|sub|mul|div|fix|float|extend|trunc|cmp|eq|ne|lt|le|gt|ge|un)[sd]f' || true)
panics=$("$nm" --defined-only "$out/fixed.elf" | awk '{print $3}' | grep -iE 'panic' || true)
echo "fixed-point avoidance + P path on $target: .text $size_text bytes"
echo "symbols linked: $("$nm" --defined-only "$out/fixed.elf" | wc -l)"
if [ -n "$panics" ]; then echo "panic paths left: $(echo "$panics" | tr '\n' ' ')"; else echo "panic paths left: none"; fi
if [ -n "$floats" ]; then
  echo "soft-float routines reachable:"; echo "$floats"; exit 1
fi
echo "soft-float routines reachable: none"
