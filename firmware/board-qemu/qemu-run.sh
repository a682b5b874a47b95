#!/usr/bin/env bash
# The cargo runner: start the ELF in QEMU (mps2-an386) with UART0 on the Pioneer port and
# UART1 on the radio port of `host-sim serve`, and decode the defmt logs. QEMU's exit
# status (0 arrived, 1 not) is the runner's.
#   PIONEER=127.0.0.1:8101 RADIO=127.0.0.1:8201 ./qemu-run.sh ELF
set -euo pipefail
elf="$1"
command -v qemu-system-arm >/dev/null || { echo "qemu-run.sh: qemu-system-arm is required (apt-get install qemu-system-arm)" >&2; exit 1; }
command -v defmt-print >/dev/null || { echo "qemu-run.sh: defmt-print is required (cargo install defmt-print --locked)" >&2; exit 1; }
qemu-system-arm -machine mps2-an386 -nographic -monitor none \
  -semihosting-config enable=on,target=native \
  -serial "tcp:${PIONEER:-127.0.0.1:8101},nodelay=on" \
  -serial "tcp:${RADIO:-127.0.0.1:8201},nodelay=on" \
  -kernel "$elf" | defmt-print -e "$elf" --log-format '{t} {L} {s}'
