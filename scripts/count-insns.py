#!/usr/bin/env python3
"""Count the guest instructions QEMU executed between two marker functions.

Usage: count-insns.py LOG START_HEX STOP_HEX
LOG is from `qemu-system-arm -d exec,nochain,in_asm -D LOG`: every translated block is
listed once with its instructions (in_asm), and every execution of a block is logged
(exec, nochain: no chaining, so none is skipped). The count of one window is the sum of
the sizes of the blocks executed from entering START until entering STOP.
Prints: windows, min, max, mean.
"""
import re,sys
log, start, stop = sys.argv[1], int(sys.argv[2],16)&~1, int(sys.argv[3],16)&~1
tb = {}
cur = None; n = 0
counts = []; inside = False; acc = 0
insn = re.compile(r'^0x([0-9a-f]+):')
trace = re.compile(r'^Trace \d+: 0x[0-9a-f]+ \[[0-9a-f]+/([0-9a-f]+)/')
for line in open(log, errors='replace'):
    if line.startswith('IN:'):
        cur = None; n = 0; continue
    m = insn.match(line)
    if m:
        a = int(m.group(1),16)
        if cur is None: cur = a
        n += 1
        tb[cur] = n
        continue
    m = trace.match(line)
    if m:
        pc = int(m.group(1),16)
        if pc == start:
            inside = True; acc = 0
        elif pc == stop and inside:
            counts.append(acc); inside = False
        if inside:
            acc += tb.get(pc, 0)
print(len(counts), min(counts) if counts else None, max(counts) if counts else None, sum(counts)//max(len(counts),1))
