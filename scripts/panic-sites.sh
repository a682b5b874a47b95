#!/usr/bin/env bash
# The panic paths left in a linked ELF: each function that calls a panic entry of core
# (core::panicking::*, the slice index and length-mismatch failures, unwrap/expect
# failures), with how many call sites and which entry. (LTO has inlined most of the firmware
# into a few functions, so a "function" here is the outermost one that kept its symbol.)
#   scripts/panic-sites.sh ELF
set -euo pipefail
bin="$(rustc --print sysroot)/lib/rustlib/$(rustc -vV | sed -n 's/host: //p')/bin"
"$bin/llvm-objdump" -d -C --no-show-raw-insn "$1" | awk '
  /^[0-9a-f]+ <.*>:$/ { fn = $0; sub(/^[0-9a-f]+ </, "", fn); sub(/>:$/, "", fn) }
  /<(core::panicking::|core::slice::index::slice_[a-z_]*fail|core::slice::[a-z_:]*len_mismatch_fail|core::option::(unwrap|expect)_failed|core::result::unwrap_failed)/ && $2 ~ /^b/ {
    t = $0; sub(/.*</, "", t); sub(/>.*/, "", t); sub(/^core::/, "", t); n[fn " -> " t]++ }
  END { for (k in n) print n[k], k }' | sort -rn \
  | sed -e 's/\$LT\$/</g; s/\$GT\$/>/g; s/\$u20\$/ /g; s/\$u7b\$/{/g; s/\$u7d\$/}/g; s/\$C\$/,/g; s/\.\./::/g; s/::h[0-9a-f]\{16\}//g; s/^_<//'
