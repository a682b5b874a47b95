#!/usr/bin/env python3
"""Write the fuzz targets' seed corpora (fuzz/seeds/TARGET/) from the golden vectors:
the ARIA packets of the firmware's wire tests, the radio frames of protocol/tests/golden.rs,
a script that connects the Node and drives it, and the shipped scenarios."""
import os, re, pathlib

root = pathlib.Path(__file__).resolve().parent
repo = root.parent

def out(target, name, data):
    d = root / "seeds" / target
    d.mkdir(parents=True, exist_ok=True)
    (d / name).write_bytes(bytes(data))

def cobs(data):
    res, block = bytearray(), bytearray()
    for b in data:
        if b == 0:
            res.append(len(block) + 1); res += block; block = bytearray()
        else:
            block.append(b)
            if len(block) == 254:
                res.append(255); res += block; block = bytearray()
    res.append(len(block) + 1); res += block
    return bytes(res)

# ARIA: every `[0xFA, 0xFB, ...]` byte array in the wire module's tests.
aria = []
for f in sorted((repo / "firmware/src/wire").glob("*.rs")):
    for m in re.finditer(r"\[\s*(0xFA,\s*0xFB,[^\]]*)\]", f.read_text()):
        aria.append(bytes(int(x, 16) for x in re.findall(r"0x([0-9A-Fa-f]{2})", m.group(1))))
for i, p in enumerate(aria):
    out("aria_stream", f"golden-{i:02}", [7] + list(p))
out("aria_stream", "all-golden", [63] + [b for p in aria for b in p])

# Radio: the golden frames, COBS-framed with their delimiters, and one bare.
text = (repo / "protocol/tests/golden.rs").read_text()
body = text[text.index("const GOLDEN"):]
body = body[: body.index("];")]
frames = [bytes(int(x, 16) for x in s.replace("\\", " ").split())
          for s in re.findall(r'"([0-9A-F \\\n]+)"', body)]
for i, fr in enumerate(frames):
    out("radio_frame", f"golden-{i}", [9] + list(cobs(fr)) + [0])
    out("radio_frame", f"golden-bare-{i}", [0] + list(fr))

# Node: mode bytes (nav / paper, DX / AT, Q16.16 / f32), then clean steps (libFuzzer's
# default length limit is 4 kB).
for mode in range(8):
    out("node", f"drive-{mode}", [mode] + [0, 0, 0, 120] * 1000)

# Scenarios: the shipped ones and the bench's (those within the 4 kB limit).
for f in sorted((repo / "host-sim/scenarios").rglob("*.toml")):
    if f.stat().st_size <= 4096:
        out("scenario", f.stem, f.read_bytes())
