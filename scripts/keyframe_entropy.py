#!/usr/bin/env python3
"""How far a better entropy coder could shrink keyframes: the zstd payload of each keyframe
against the ideal cost of adaptive arithmetic coding of its codes under simple context
models (no coder is built; the cost is the sum of -log2 of each code's adaptive probability).

    findernet encode SCAN -o K.kf      # for each scan
    python3 scripts/keyframe_entropy.py K.kf [...]

Needs the `zstd` command; reads keyframes of the shipped model at 6 bits (4 x 32 x 32 codes),
plain or row-delta. The models, per latent channel (codes row-major):
order 0; the left neighbour's code (16 buckets, and a 17th at the row's start) as the context; the LOCO-I median
predictor's residual, alone and with the local gradient (8 buckets) as the context.
Counts start at 1/2 (Krichevsky-Trofimov), so the cost includes learning the model.
"""

import math
import subprocess
import sys

ZSTD_MAGIC = bytes([0x28, 0xB5, 0x2F, 0xFD])
SIDE = 32
LEVELS = 64


def codes(path):
    data = open(path, "rb").read()
    start = data.find(ZSTD_MAGIC)
    if start < 0:
        sys.exit(f"{path}: no zstd frame (not a keyframe?)")
    # The frame runs to the CRC-32 at the end of the keyframe.
    raw = list(subprocess.run(["zstd", "-d", "-c"], input=data[start:-4], capture_output=True, check=True).stdout)
    if max(raw) >= LEVELS:
        # The encoder sent the row-delta payload (differences wrap modulo 256, so a falling
        # code shows as 193-255; plain codes stay below 2^bits): undo it row by row.
        for row in range(0, len(raw), SIDE):
            for k in range(row + 1, row + SIDE):
                raw[k] = (raw[k] + raw[k - 1]) % 256
    if len(raw) % (SIDE * SIDE) or max(raw) >= LEVELS:
        sys.exit(f"{path}: not {SIDE} x {SIDE} codes of {LEVELS} levels (the shipped model at 6 bits)")
    return data, len(data) - start - 4, raw


def adaptive_bytes(symbols, context_of):
    tables, bits = {}, 0.0
    for i, s in enumerate(symbols):
        t = tables.setdefault(context_of(i), [0.5] * LEVELS + [0.5 * LEVELS])
        bits -= math.log2(t[s] / t[LEVELS])
        t[s] += 1
        t[LEVELS] += 1
    return bits / 8


def med_residuals(ch):
    def predict(i):
        left = ch[i - 1] if i % SIDE else None
        up = ch[i - SIDE] if i >= SIDE else None
        if left is None or up is None:
            return left if up is None and left is not None else up if up is not None else LEVELS // 2
        corner = ch[i - SIDE - 1]
        if corner >= max(left, up):
            return min(left, up)
        return max(left, up) if corner <= min(left, up) else left + up - corner

    return [(ch[i] - predict(i)) % LEVELS for i in range(len(ch))]


def gradient(ch, i):
    left = ch[i - 1] if i % SIDE else 0
    up = ch[i - SIDE] if i >= SIDE else 0
    corner = ch[i - SIDE - 1] if i >= SIDE and i % SIDE else 0
    return min((abs(left - corner) + abs(up - corner)) // 2, 7)


def main(paths):
    print("keyframe | bytes | zstd payload | order 0 | left context | median residual | residual + gradient")
    for path in paths:
        data, payload, x = codes(path)
        cost = [0.0] * 4
        for k in range(len(x) // (SIDE * SIDE)):
            ch = x[k * SIDE * SIDE:(k + 1) * SIDE * SIDE]
            res = med_residuals(ch)
            cost[0] += adaptive_bytes(ch, lambda i: 0)
            cost[1] += adaptive_bytes(ch, lambda i, ch=ch: (ch[i - 1] if i % SIDE else LEVELS) // 4)
            cost[2] += adaptive_bytes(res, lambda i: 0)
            cost[3] += adaptive_bytes(res, lambda i, ch=ch: gradient(ch, i))
        print(f"{path} | {len(data)} | {payload} | " + " | ".join(f"{c:.0f}" for c in cost))


if __name__ == "__main__":
    main(sys.argv[1:])
