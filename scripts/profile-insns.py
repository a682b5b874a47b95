#!/usr/bin/env python3
"""Where the instructions of the measured windows go, by function.

Usage: profile-insns.py LOG START_HEX STOP_HEX NM_FILE
LOG as for count-insns.py; NM_FILE is `llvm-nm -n -C ELF` output. Prints the functions
that executed the most instructions between the markers, summed over all windows, with
their share.
"""
import bisect, re, sys
log, start, stop, nm = sys.argv[1], int(sys.argv[2], 16) & ~1, int(sys.argv[3], 16) & ~1, sys.argv[4]
syms = []
for line in open(nm, errors='replace'):
    parts = line.split(None, 2)
    if len(parts) == 3 and parts[1] in 'tTwW':
        syms.append((int(parts[0], 16) & ~1, parts[2].strip()))
syms.sort()
addrs = [a for a, _ in syms]
def name(pc):
    i = bisect.bisect_right(addrs, pc) - 1
    return syms[i][1] if i >= 0 else '?'
tb = {}; cur = None; n = 0; inside = False; per = {}; total = 0
insn = re.compile(r'^0x([0-9a-f]+):')
trace = re.compile(r'^Trace \d+: 0x[0-9a-f]+ \[[0-9a-f]+/([0-9a-f]+)/')
for line in open(log, errors='replace'):
    if line.startswith('IN:'):
        cur = None; n = 0; continue
    m = insn.match(line)
    if m:
        a = int(m.group(1), 16)
        if cur is None: cur = a
        n += 1; tb[cur] = n; continue
    m = trace.match(line)
    if m:
        pc = int(m.group(1), 16)
        if pc == start: inside = True
        elif pc == stop: inside = False
        if inside:
            k = tb.get(pc, 0); f = name(pc)
            per[f] = per.get(f, 0) + k; total += k
for f, k in sorted(per.items(), key=lambda x: -x[1])[:25]:
    print(f"{100.0 * k / total:5.1f}%  {k:>9}  {f[:110]}")
