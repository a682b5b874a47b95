#!/usr/bin/env python3
"""Count the guest instructions QEMU executed between two marker functions.

Usage: count-insns.py LOG START_HEX STOP_HEX [NM_FILE]
LOG is from `qemu-system-arm -d exec,nochain,in_asm -D LOG`: every translated block is
listed once with its instructions (in_asm), and every execution of a block is logged
(exec, nochain: no chaining, so none is skipped). The count of one window is the sum of
the sizes of the blocks executed from entering START until entering STOP.
Prints: windows, min, max, mean.
With NM_FILE (`llvm-nm -n -C ELF` output) it prints instead where the windows'
instructions went: the 25 functions that executed the most, with their share.
"""
import bisect, re, sys
log, start, stop = sys.argv[1], int(sys.argv[2], 16) & ~1, int(sys.argv[3], 16) & ~1
syms = []
if len(sys.argv) > 4:
    for line in open(sys.argv[4], errors='replace'):
        parts = line.split(None, 2)
        if len(parts) == 3 and parts[1] in 'tTwW':
            syms.append((int(parts[0], 16) & ~1, parts[2].strip()))
    syms.sort()
addrs = [a for a, _ in syms]
def name(pc):
    i = bisect.bisect_right(addrs, pc) - 1
    return syms[i][1] if i >= 0 else '?'
tb = {}
cur = None; n = 0
counts = []; inside = False; acc = 0; per = {}
insn = re.compile(r'^0x([0-9a-f]+):')
trace = re.compile(r'^Trace \d+: 0x[0-9a-f]+ \[[0-9a-f]+/([0-9a-f]+)/')
for line in open(log, errors='replace'):
    if line.startswith('IN:'):
        cur = None; n = 0; continue
    m = insn.match(line)
    if m:
        a = int(m.group(1), 16)
        if cur is None: cur = a
        n += 1
        tb[cur] = n
        continue
    m = trace.match(line)
    if m:
        pc = int(m.group(1), 16)
        if pc == start:
            inside = True; acc = 0
        elif pc == stop and inside:
            counts.append(acc); inside = False
        if inside:
            k = tb.get(pc, 0)
            acc += k
            if syms:
                f = name(pc)
                per[f] = per.get(f, 0) + k
if syms:
    total = max(sum(per.values()), 1)
    for f, k in sorted(per.items(), key=lambda x: -x[1])[:25]:
        print(f"{100.0 * k / total:5.1f}%  {k:>9}  {f[:110]}")
else:
    print(len(counts), min(counts) if counts else None, max(counts) if counts else None, sum(counts)//max(len(counts),1))
