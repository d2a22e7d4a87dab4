#!/usr/bin/env python3
"""Rate-distortion sweep: loop detection (AP-FN) and loop closure (TE, RE) against the bytes
of a keyframe on the wire, for several latent quantisations.

Runs `findernet eval --only-ours --bits B --json` per bit width (outside CI: about 4 minutes
each on 2 cores for LUF-like sequence 4), then prints a Markdown table and writes an SVG plot.

    python3 scripts/rate_distortion.py --seq data/luf4 --bits 8 6 4 3 2 \
        --findernet target/release/findernet --out docs/rate-distortion.svg [--json-dir runs/rd]
"""
import argparse
import json
import os
import subprocess


def run(findernet, seq, bits, json_dir):
    path = os.path.join(json_dir, f"rd_{bits}.json") if json_dir else None
    if path and os.path.exists(path) and os.path.getsize(path) > 0:
        with open(path) as f:
            return json.load(f)
    out = subprocess.run([findernet, "eval", "--seq", seq, "--only-ours", "--bits", str(bits), "--json"],
                         check=True, capture_output=True, text=True).stdout
    if path:
        os.makedirs(json_dir, exist_ok=True)
        with open(path, "w") as f:
            f.write(out)
    return json.loads(out)


def panel(x0, y0, w, h, points, ylabel, ymin, ymax, fmt):
    """One scatter-line panel: points = [(bytes, value, label)]."""
    xs = [p[0] for p in points]
    xmin, xmax = 0, max(xs) * 1.1
    sx = lambda v: x0 + (v - xmin) / (xmax - xmin) * w
    sy = lambda v: y0 + h - (v - ymin) / (ymax - ymin) * h
    s = [f'<rect x="{x0}" y="{y0}" width="{w}" height="{h}" fill="none" stroke="#444"/>']
    for k in range(5):
        v = ymin + (ymax - ymin) * k / 4
        s.append(f'<text x="{x0 - 6}" y="{sy(v) + 4:.1f}" font-size="11" text-anchor="end">{fmt(v)}</text>')
        s.append(f'<line x1="{x0}" x2="{x0 + w}" y1="{sy(v):.1f}" y2="{sy(v):.1f}" stroke="#ddd"/>')
    for k in range(5):
        v = xmin + (xmax - xmin) * k / 4
        s.append(f'<text x="{sx(v):.1f}" y="{y0 + h + 16}" font-size="11" text-anchor="middle">{v:.0f}</text>')
    pts = sorted(points)
    s.append('<polyline fill="none" stroke="#1f77b4" stroke-width="2" points="'
             + " ".join(f"{sx(p[0]):.1f},{sy(p[1]):.1f}" for p in pts) + '"/>')
    for b, v, label in pts:
        s.append(f'<circle cx="{sx(b):.1f}" cy="{sy(v):.1f}" r="4" fill="#1f77b4"/>')
        s.append(f'<text x="{sx(b) + 6:.1f}" y="{sy(v) - 6:.1f}" font-size="11">{label}</text>')
    s.append(f'<text x="{x0 + w / 2}" y="{y0 + h + 34}" font-size="12" text-anchor="middle">bytes per keyframe (mean over the sequence)</text>')
    s.append(f'<text x="{x0}" y="{y0 - 8}" font-size="13">{ylabel}</text>')
    return "\n".join(s)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seq", required=True)
    ap.add_argument("--bits", type=int, nargs="+", default=[8, 6, 4, 3, 2])
    ap.add_argument("--findernet", default="target/release/findernet")
    ap.add_argument("--out", default="docs/rate-distortion.svg")
    ap.add_argument("--json-dir", default=None, help="keep (and reuse) each run's JSON here")
    a = ap.parse_args()
    rows = [(b, run(a.findernet, a.seq, b, a.json_dir)) for b in a.bits]
    print("| bits | bytes / keyframe | AP-FN | AP-FP | yaw err median (deg) | TE median (m) | RE median (deg) | closure success |")
    print("|---|---|---|---|---|---|---|---|")
    # A median is null in the JSON when more than half the pairs failed (infinitely wrong).
    f = lambda v, d: "fails (over half the pairs)" if v is None else f"{v:.{d}f}"
    for b, r in rows:
        print(f"| {b} | {r['bytes_per_keyframe']:.0f} | {r['ap_fn']:.3f} | {r['ap_fp']:.3f} | {f(r['yaw_err_median_deg'], 2)} "
              f"| {f(r['te_median_m'], 3)} | {f(r['re_median_deg'], 3)} | {100 * r['success_rate']:.1f} % |")
    ap_pts = [(r["bytes_per_keyframe"], r["ap_fn"], f"{b} bits") for b, r in rows]
    te_pts = [(r["bytes_per_keyframe"], r["te_median_m"], f"{b} bits") for b, r in rows if r["te_median_m"] is not None]
    te_max = max(p[1] for p in te_pts) * 1.2
    svg = ['<svg xmlns="http://www.w3.org/2000/svg" width="900" height="360" font-family="sans-serif">',
           '<rect width="900" height="360" fill="white"/>',
           panel(70, 40, 340, 250, ap_pts, "AP-FN (LCDNet protocol 2), LUF-like sequence 4", 0.0, 1.0, lambda v: f"{v:.2f}"),
           panel(530, 40, 340, 250, te_pts, "loop closure TE median (m); missing: fails", 0.0, te_max, lambda v: f"{v:.3f}"),
           "</svg>"]
    with open(a.out, "w") as f:
        f.write("\n".join(svg) + "\n")
    print(f"plot written to {a.out}")


if __name__ == "__main__":
    main()
