#!/usr/bin/env bash
# The panic paths left in a linked ELF: each function that calls into core::panicking,
# with how many call sites and which panic entry. (LTO has inlined most of the firmware
# into a few functions, so a "function" here is the outermost one that kept its symbol.)
#   scripts/panic-sites.sh ELF
set -euo pipefail
bin="$(rustc --print sysroot)/lib/rustlib/$(rustc -vV | sed -n 's/host: //p')/bin"
"$bin/llvm-objdump" -d -C --no-show-raw-insn "$1" | awk '
  /^[0-9a-f]+ <.*>:$/ { fn = $0; sub(/^[0-9a-f]+ </, "", fn); sub(/>:$/, "", fn) }
  /core::panicking::/ && $2 ~ /^b/ { t = $0; sub(/.*<core::panicking::/, "", t); sub(/>.*/, "", t); n[fn " -> " t]++ }
  END { for (k in n) print n[k], k }' | sort -rn \
  | sed -e 's/\$LT\$/</g; s/\$GT\$/>/g; s/\$u20\$/ /g; s/\$u7b\$/{/g; s/\$u7d\$/}/g; s/\$C\$/,/g; s/\.\./::/g; s/::h[0-9a-f]\{16\}//g; s/^_<//'
