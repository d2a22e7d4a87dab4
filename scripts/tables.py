#!/usr/bin/env python3
"""Regenerate the tables of docs/EVALUATION.md and docs/SIMULATOR.md from the report JSON
files in docs/results/.

Each table stands between `<!-- table:NAME -->` and `<!-- /table:NAME -->` in the document
and is rewritten from the reports; everything else in the document is left as it is. Every
report carries its provenance (commit, date, machine, command), listed under each table.

    python3 scripts/tables.py [--check]

With --check nothing is written; the exit code is 1 when a table is out of date.
"""

import json
import pathlib
import re
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent
RESULTS = ROOT / "docs" / "results"
DOCS = [ROOT / "docs" / "EVALUATION.md", ROOT / "docs" / "SIMULATOR.md", ROOT / "docs" / "MODEL.md"]

# Published Recall@1 (%) on the same images (BEVPlace, ICCV 2023, Table 2).
PUBLISHED = {
    "BEVPlace (ICCV 2023)": {"00": 99.7, "02": 98.1, "05": 99.3, "06": 100.0},
    "OverlapTransformer": {"00": 96.7, "02": 80.1, "05": 91.9, "06": 95.6},
    "MinkLoc3D-V2": {"00": 95.9, "02": 72.3, "05": 86.4, "06": 80.4},
    "PointNetVLAD": {"00": 91.6, "02": 62.3, "05": 76.9, "06": 77.8},
}
BEV_SEQS = ["00", "02", "05", "06"]


def load(pattern):
    return {p.stem: json.loads(p.read_text()) for p in sorted(RESULTS.glob(pattern))}


def pct(v):
    return "-" if v is None else f"{100 * v:.1f}"


def provenance(reports):
    lines = []
    for name, r in reports.items():
        p = r.get("provenance", {})
        lines.append(f"- `{name}.json`: {p.get('commit', '?')}, {p.get('date', '?')}, {p.get('machine', '?')}: `{p.get('command', '?')}`")
    return "\n".join(lines)


def bev_recall():
    reps = {f"bev_{s}": r for s, r in ((s, load(f"bev_{s}.json").get(f"bev_{s}")) for s in BEV_SEQS) if r}
    if not reps:
        return None
    by_seq = {r["sequence"]: r for r in reps.values()}
    head = "| method | " + " | ".join(BEV_SEQS) + " |\n|---|" + "---|" * len(BEV_SEQS) + "\n"
    rows = []

    def row(name, get):
        rows.append(f"| {name} | " + " | ".join(get(by_seq[s]) if s in by_seq else "-" for s in BEV_SEQS) + " |")

    row("findernet, Recall@1 (key + verification)", lambda r: f"**{pct(r['recall_at_1'])}**")
    row("findernet, Recall@5", lambda r: pct(r["recall_at_5"]))
    row("findernet, Recall@10", lambda r: pct(r["recall_at_10"]))
    row("findernet, rotated images, Recall@1", lambda r: pct(r["rotated"]["recall_at_1"]) if r.get("rotated") else "-")
    row("findernet key alone (no verification), Recall@1", lambda r: pct(r["key_recall_at_1"]))
    row("candidates verified hold a positive", lambda r: pct(r["key_recall_at_k"]))
    for name, label in [("scan_context_density", "Scan Context on the density image (ring key + column shift)"),
                        ("scan_context_ring_key", "its ring-key pre-filter alone")]:
        row(label, lambda r, n=name: pct(r["baselines"].get(n, {}).get("recall_at_1")))
        row(label + ", rotated", lambda r, n=name: pct(r["baselines"].get(n, {}).get("rotated_recall_at_1")))
    for name, vals in PUBLISHED.items():
        rows.append(f"| {name} (published) | " + " | ".join(f"{vals[s]:.1f}" for s in BEV_SEQS) + " |")
    row("queries", lambda r: str(r["queries"]))
    row("query time median / p99 (ms)", lambda r: f"{r['query_ms_median']:.1f} / {r['query_ms_p99']:.1f}")
    row("of it the search (candidates, DYT, verification), median (ms)",
        lambda r: f"{r['search_ms_median']:.1f}" if "search_ms_median" in r else "not recorded")
    return head + "\n".join(rows) + "\n\n" + provenance(reps)


def bev_registration():
    reps = {f"bev_{s}": r for s, r in ((s, load(f"bev_{s}.json").get(f"bev_{s}")) for s in BEV_SEQS + ["val00"]) if r}
    if not reps or not any(r.get("registration") for r in reps.values()):
        return None
    head = "| sequence | images | keypoints | pairs | success | TE median (m) | yaw median (deg) | TE / yaw median of the registered | DYT yaw error median / p95 (deg) |\n|---|---|---|---|---|---|---|---|---|\n"
    med = lambda v: "inf" if v is None else f"{v:.3f}"
    rows = []
    for r in sorted(reps.values(), key=lambda r: r["sequence"]):
        for variant, v in [("plain", r), ("rotated", r.get("rotated"))]:
            if not v:
                continue
            for kind, key in [("ours (learned, classical fallback)", "registration"), ("learned alone", "registration_learned"), ("classical alone", "registration_classical"),
                              ("ours, each query against its own pass (control)", "same_pass_registration")]:
                g = v.get(key)
                if g:
                    rows.append(f"| {r['sequence']} | {variant} | {kind} | {g['pairs']} | {pct(g['success_rate'])} % | {med(g['te_median_m'])} | {med(g['yaw_median_deg'])} | {g['te_m']['median']:.3f} / {g['yaw_deg']['median']:.3f} | {g['dyt_yaw_err_deg']['median']:.2f} / {g['dyt_yaw_err_deg']['p95']:.1f} |")
    return head + "\n".join(rows)


def bev_registration_offset():
    """Our registration's success by the pairs' true offset (1 m bands), and of the own-pass control."""
    reps = {f"bev_{s}": r for s, r in ((s, load(f"bev_{s}.json").get(f"bev_{s}")) for s in BEV_SEQS) if r}
    if not any((r.get("registration") or {}).get("by_offset") for r in reps.values()):
        return None
    edges = list(range(6))
    head = ("| sequence | images | pairs | " + " | ".join(f"{e}-{e + 1} m" for e in edges) + " |\n|---|---|---|"
            + "---|" * len(edges) + "\n")
    rows = []
    for r in sorted(reps.values(), key=lambda r: r["sequence"]):
        for variant, v in [("plain", r), ("rotated", r.get("rotated"))]:
            for kind, key in [("", "registration"), (", own pass (control)", "same_pass_registration")]:
                g = (v or {}).get(key)
                if not g or not g.get("by_offset"):
                    continue
                band = {int(b["from_m"]): b for b in g["by_offset"]}
                cells = [f"{pct(band[e]['success_rate'])} % ({band[e]['pairs']})" if e in band else "-" for e in edges]
                rows.append(f"| {r['sequence']} | {variant}{kind} | {g['pairs']} | " + " | ".join(cells) + " |")
    return head + "\n".join(rows)


def bev_ap():
    reps = {f"bev_{s}": r for s, r in ((s, load(f"bev_{s}.json").get(f"bev_{s}")) for s in BEV_SEQS) if r}
    if not reps or not any(r.get("ap_fn") is not None for r in reps.values()):
        return None
    by_seq = {r["sequence"]: r for r in reps.values()}
    head = "| | " + " | ".join(BEV_SEQS) + " |\n|---|" + "---|" * len(BEV_SEQS) + "\n"
    f3 = lambda v: "-" if v is None else f"{v:.3f}"
    rows = [
        "| AP-FN | " + " | ".join(f3(by_seq[s].get("ap_fn")) if s in by_seq else "-" for s in BEV_SEQS) + " |",
        "| AP-FP | " + " | ".join(f3(by_seq[s].get("ap_fp")) if s in by_seq else "-" for s in BEV_SEQS) + " |",
        "| AP-FN, rotated | " + " | ".join(f3((by_seq[s].get("rotated") or {}).get("ap_fn")) if s in by_seq else "-" for s in BEV_SEQS) + " |",
    ]
    return head + "\n".join(rows)


def bev_val_sweep(name="bev_val_sweep", command="scripts/bev_registration_sweep.sh"):
    path = RESULTS / f"{name}.json"
    if not path.is_file():
        return None
    rows = json.loads(path.read_text())["validation_sweep"]
    head = ("| yaw hypotheses | fan | spectral peaks | tries per registration | success, plain | success, rotated "
            "| Recall@1 plain / rotated |\n|---|---|---|---|---|---|---|\n")
    body = []
    for r in rows:
        fan = "none" if r["yaw_fan_steps"] == 0 else f"{r['yaw_fan_steps']} x {r['yaw_fan_deg']:g} deg"
        p = r.get("spectral_peaks", 0)
        tries = f"{r['tries_per_registration']}" + (f" + up to {2 * p}" if p else "")
        body.append(f"| {r['yaw_hypotheses']} | {fan} | {p} | {tries} | {pct(r['plain']['success_rate'])} % | "
                    f"{pct(r['rotated']['success_rate'])} % | {pct(r['plain']['recall_at_1'])} / {pct(r['rotated']['recall_at_1'])} |")
    p = rows[0]["provenance"][0] if rows else {}
    n = rows[0]["plain"] if rows else {}
    note = (f"\n\n{n.get('queries', '?')} validation queries, {n.get('pairs', '?')} positive pairs. `{name}.json`: "
            f"{p.get('commit', '?')}, {p.get('machine', '?')}: `{command}`")
    return head + "\n".join(body) + note


def bev_val_spectral2():
    """One spectral peak against two, the same split, one run after the other (session 50)."""
    return bev_val_sweep("bev_val_spectral2", "FINDERNET_SWEEP_SETTINGS='h3f2d6s1:3:2:6:1 h3f2d6s2:3:2:6:2' "
                         "scripts/bev_registration_sweep.sh runs/bev_val_spectral2 docs/results/bev_val_spectral2.json")


def recall_cells(plain, rotated):
    """A validation row's Recall@1, key Recall@1 and candidates' ceiling, plain / rotated, as three cells."""
    return " | ".join(f"{pct(plain[k])} / {pct(rotated[k])}" for k in ["recall_at_1", "key_recall_at_1", "key_recall_at_k"])


def bev_val_search():
    """The place search's settings on the validation split (scripts/bev_search_sweep.sh)."""
    path = RESULTS / "bev_val_search.json"
    if not path.is_file():
        return None
    rows = json.loads(path.read_text())["search_sweep"]
    head = ("| keys per frame | DYT yaws per verification | Recall@1 plain / rotated | key alone, Recall@1 plain / rotated "
            "| candidates hold a positive, plain / rotated | query / search time, plain (ms; mean of the two parts' medians) |\n|---|---|---|---|---|---|\n")
    body = []
    for r in rows:
        s, pl, ro = r["search"], r["plain"], r["rotated"]
        body.append(f"| {s['key_turns']} | {s['verify_yaw_hypotheses']} | {recall_cells(pl, ro)} | "
                    f"{pl['query_ms_median']:.1f} / {pl['search_ms_median']:.1f} |")
    p = rows[0]["provenance"][0] if rows else {}
    n = rows[0]["plain"]["queries"] if rows else "?"
    note = (f"\n\n{n} validation queries. `bev_val_search.json`: {p.get('commit', '?')}, {p.get('machine', '?')}: "
            "`scripts/bev_search_sweep.sh` (the settings one after the other, nothing else running)")
    return head + "\n".join(body) + note


def bev_val_settings(name, command, aside="one setting after the other, nothing else running"):
    """Settings compared on the validation split by `scripts/bev_search_sweep.sh` into NAME.json."""
    path = RESULTS / f"{name}.json"
    if not path.is_file():
        return None
    rows = json.loads(path.read_text())["search_sweep"]
    reg = lambda v, k: f"{pct(v[k]['success_rate'])} %" if k in v else "-"
    head = ("| setting | flags | positives within (m) | Recall@1 plain / rotated | key alone, Recall@1 plain / rotated "
            "| candidates hold a positive, plain / rotated | registration, plain / rotated (pairs) "
            "| registered but wrong, plain / rotated "
            "| own-pass control, plain | TE median per part, plain: registration / own pass (m) "
            "| query / search time, plain (ms) |\n|---|---|---|---|---|---|---|---|---|---|---|\n")
    def wrong(v):
        g = v.get("registration")
        return "-" if not g or "registered" not in g else str(g["registered"] - round(g["success_rate"] * g["pairs"]))
    te = lambda v, k: ", ".join(f"{t:.2f}" for t in v[k]["te_median_m_per_part"]) if k in v else "-"
    body = []
    for r in rows:
        pl, ro = r["plain"], r["rotated"]
        pairs = pl["registration"]["pairs"] if "registration" in pl else "-"
        flags = " ".join(f"`{f}`" for f in r["flags"]) or "(defaults)"
        body.append(f"| {r['setting']} | {flags} | {r.get('positive_radius_m', 5):g} | {recall_cells(pl, ro)} | "
                    f"{reg(pl, 'registration')} / {reg(ro, 'registration')} ({pairs}) | {wrong(pl)} / {wrong(ro)} | "
                    f"{reg(pl, 'same_pass_registration')} | "
                    f"{te(pl, 'registration')} / {te(pl, 'same_pass_registration')} | "
                    f"{pl['query_ms_median']:.1f} / {pl['search_ms_median']:.1f} |")
    p = rows[0]["provenance"][0] if rows else {}
    n = rows[0]["plain"]["queries"] if rows else "?"
    note = (f"\n\n{n} validation queries (positives at least 200 frames back). `{name}.json`: "
            f"{p.get('commit', '?')}, {p.get('machine', '?')}: `{command}` ({aside})")
    return head + "\n".join(body) + note


def bev_val_corr():
    """The dense translation search's score line on the validation pairs up to 8 m (scripts/bev_search_sweep.sh)."""
    path = RESULTS / "bev_val_corr.json"
    if not path.is_file():
        return None
    rows = json.loads(path.read_text())["search_sweep"]
    head = ("| setting | dense search: up to (m), from a score of, peaks per yaw | registration, plain / rotated (pairs) "
            "| registered, plain / rotated (of them by the dense search) | registered but wrong, plain / rotated "
            "| Recall@1 plain / rotated |\n|---|---|---|---|---|---|\n")
    body = []
    for r in rows:
        c, pl, ro = r["register"]["correlation"], r["plain"], r["rotated"]
        reach = f"{c['max_shift_m']:g}, {c['min_score']:g}, {c.get('peaks', 1)}" if c["max_shift_m"] > 0 else "off"
        g = [v["registration"] for v in (pl, ro)]
        wrong = [x["registered"] - round(x["success_rate"] * x["pairs"]) for x in g]
        body.append(f"| {r['setting']} | {reach} | {pct(g[0]['success_rate'])} % / {pct(g[1]['success_rate'])} % ({g[0]['pairs']}) | "
                    f"{g[0]['registered']} ({g[0]['by_correlation']}) / {g[1]['registered']} ({g[1]['by_correlation']}) | "
                    f"{wrong[0]} / {wrong[1]} | {pct(pl['recall_at_1'])} / {pct(ro['recall_at_1'])} |")
    p = rows[0]["provenance"][0] if rows else {}
    n = rows[0]["plain"]["queries"] if rows else "?"
    note = (f"\n\n{n} validation queries (positives within 8 m, at least 200 frames back). `bev_val_corr.json`: "
            f"{p.get('commit', '?')}, {p.get('machine', '?')}: `FINDERNET_SEARCH_SETTINGS='base: c03:--register-set=correlation.max_shift_m=10,"
            "--register-set=correlation.min_score=0.3 ...' FINDERNET_SWEEP_FLAGS='--pair-step 4 --positive-radius 8 --no-same-pass' "
            "scripts/bev_search_sweep.sh runs/bev_val_corr docs/results/bev_val_corr.json` (one setting after the other; "
            "c01 and c02 in a second call into the same directory, c04p3 and c04p5 in a third, from the build with `peaks`)")
    return head + "\n".join(body) + note


def bev_val_spectral():
    """The spectral yaw hypotheses against the BEV default, on the same validation split."""
    return bev_val_sweep("bev_val_spectral", "FINDERNET_SWEEP_SETTINGS='h3f2d6:3:2:6 h3f2d6s1:3:2:6:1' "
                         "scripts/bev_registration_sweep.sh runs/bev_val_spectral docs/results/bev_val_spectral.json")

# `findernet eval` reports (docs/results/eval_*.json): the model's figures at the top level,
# every peer and ablation under `baselines`.
PLACE_ROWS = [
    (None, "findernet{model}"),
    ("map_closures", "MapClosures 2.2 (a candidate per local map; odometry: see the text)"),
    ("scancontext", "Scan Context, reference parameters (sensor frame, +2 m)"),
    ("scancontext_python", "Scan Context, the authors' Python port (sensor frame, +2 m, 0.5 m voxels, heights >= 0)"),
    ("scancontext_canonical", "Scan Context on our canonical frame"),
    ("no_canonicalisation", "findernet without canonicalisation (inference-time ablation)"),
    ("no_dyt", "findernet without DYT (inference-time ablation)"),
    ("retrained_no_canonicalisation", "findernet retrained without canonicalisation (retrained ablation)"),
    ("retrained_no_dyt", "findernet retrained without DYT (retrained ablation)"),
]
CLOSURE_ROWS = [
    (None, "findernet{model}, from keyframes (learned keypoints, classical fallback)"),
    ("closure_learned_no_fallback", "learned keypoints alone (no fallback)"),
    ("closure_classical_keypoints", "classical keypoints alone (Harris + yaw-steered BRIEF)"),
    ("closure_no_refinement", "findernet without the dense refinement"),
    ("closure_uncompressed_dems", "learned keypoints on the uncompressed DEMs"),
    ("icp_from_scancontext_yaw", "point-to-plane ICP from Scan Context's yaw, raw clouds"),
    ("icp", "point-to-plane ICP from identity, raw clouds"),
]


def num(v, digits=3):
    return "-" if v is None else f"{v:.{digits}f}"


def seq_name(r):
    return pathlib.Path(r["sequence"]).name


def model_label(r, label):
    """The model's row label: `{model}` names the shipped model, or the folder given with
    `--model`."""
    cmd = r["provenance"]["command"].split()
    if "--model" in cmd and cmd.index("--model") + 1 < len(cmd):
        return label.format(model=f", model `{pathlib.Path(cmd[cmd.index('--model') + 1]).name}`")
    return label.format(model=" (shipped model)")


def method_table(needs, head, rows, cells):
    """One row per method of each eval report that holds the key `needs`: the model's
    figures at the top level, a peer's under `baselines`."""
    reps = {k: r for k, r in load("eval_*.json").items() if needs in r}
    if not reps:
        return None
    body = []
    for r in reps.values():
        for key, label in rows:
            m = r if key is None else r["baselines"].get(key)
            if m is not None:
                label = model_label(r, label) if key is None else label
                body.append(f"| {seq_name(r)} | {label} | " + " | ".join(cells(m, r)) + " |")
    return head + "\n".join(body) + "\n\n" + provenance(reps)


def retrieval_recalls(m, r):
    """The pre-filter's recall@10 (its first ten, and the first ten after the learned
    distance re-ranked all K), and the recall of all K candidates with K. A report from
    before the re-ranked figure had K = 10, where the three are one."""
    k = r["protocol"]["k"]
    if m.get("recall_at_k") is None:
        return ["-", "-"]
    first = (m.get("key_recall_at_10"), m.get("reranked_recall_at_10"))
    if first[0] is None and k == 10:
        first = (m["recall_at_k"], m["recall_at_k"])
    return [" / ".join(num(x) for x in first), f"{num(m['recall_at_k'])} ({k})"]


def eval_place():
    head = ("| sequence | method | AP-FP | AP-FN | recall@1 | AP-Pairs | gated AP (GT) | yaw err median (deg) "
            "| recall@10: key / re-ranked | recall of the K candidates (K) | ms / query |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|\n")
    return method_table("ap_fn", head, PLACE_ROWS, lambda m, r: [
        num(m["ap_fp"]), num(m["ap_fn"]), num(m.get("recall_at_1")), num(m.get("ap_pairs")),
        num(m.get("gated_ap_uses_ground_truth")), num(m.get("yaw_err_median_deg"), 2), *retrieval_recalls(m, r),
        num(m.get("ms_per_query"), 2)])


def direction(m, which):
    """Success, TE and RE medians of the pairs revisited in one direction ("same" or
    "reverse"); "-" for a report from before the split."""
    d = (m.get("by_direction") or {}).get(which)
    if d is None:
        return "-"
    if d["pairs"] == 0:
        return "no pair"
    return f"{pct(d['success_rate'])} % of {d['pairs']} ({num(d['te_median_m'])} m, {num(d['re_median_deg'], 2)} deg)"


def eval_closure():
    head = ("| sequence | method | TE median (m) | RE 3-D median (deg) | RE yaw median (deg) | success | registered "
            "| same direction: success (TE, RE medians) | reverse: success (TE, RE medians) | ms / pair |\n"
            "|---|---|---|---|---|---|---|---|---|---|\n")
    return method_table("success_rate", head, CLOSURE_ROWS, lambda m, r: [
        num(m["te_median_m"]), num(m["re_median_deg"]), num(m["re_yaw_median_deg"]), f"{pct(m['success_rate'])} %",
        f"{m['registered']} / {m['pairs']}", direction(m, "same"), direction(m, "reverse"), num(m["ms_per_pair"], 1)])


def held(m):
    """Loops the broker's pose graph held, and those it left out (thinned), from its stats."""
    if not m:
        return "all (no thinning)"
    return f"{m['loops']} ({m.get('thinned', 0)})"


def swarm_map():
    """Per agent of each swarm report: ATE of its odometry, of the broker's pose graph and of
    the graph with its own loops only, and its place in the common frame; then what the
    consistency check did with one loop in ten made wrong."""
    reports = load("swarm_map_*.json")
    if not reports:
        return None
    rows = ["| run | agent | keyframes | ATE odometry (m) | ATE optimised (m) | lower by | ATE own loops only (m) "
            "| frame error (m / deg) |", "|---|---|---|---|---|---|---|---|"]
    wrong = ["", "| run | loops | between agents | precision | made wrong | rejected | of them wrong | mean ATE clean / with wrong (m) "
             "| broker latency p99 (ms) | broker CPU (ms / keyframe) | loops in the broker's graph (thinned) |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in reports.items():
        for t in r["trajectories"]:
            frame = "reference" if t["frame_te_m"] is None else f"{num(t['frame_te_m'], 2)} / {num(t['frame_re_deg'], 2)}"
            rows.append(f"| {name} | {t['agent']} | {t['keyframes']} | {num(t['ate_odometry_m'], 2)} | "
                        f"{num(t['ate_optimised_m'], 2)} | {pct(t['ate_reduction'])} % | {num(t['ate_own_loops_m'], 2)} | {frame} |")
        w = r["wrong_loops"]
        cpu = 1e3 * r["processes"]["broker"]["cpu_s"] / max(r["keyframes_stored"], 1)
        wrong.append(f"| {name} | {r['loops_found']} | {r['loops_between_agents']} | {num(r['loop_precision'])} | {w['injected']} | "
                     f"{w['rejected']} | {w['rejected_injected']} | {num(w['ate_clean_m'], 2)} / {num(w['ate_with_wrong_m'], 2)} | "
                     f"{num(r['latency_p99_ms'], 0)} | {num(cpu, 1)} | {held(r.get('map'))} |")
    return "\n".join(rows + wrong) + "\n\n" + provenance(reports)


def loop_spacing():
    """The loop-thinning distance swept on the development world 5: the stored graph of one
    swarm optimised again at each `loop_spacing_m`, loops held and each agent's ATE."""
    reports = load("dev_luf5_loop_spacing*.json")
    if not reports:
        return None
    rows = ["| run | loop_spacing_m | loops held (thinned) | ATE optimised per agent (m) | mean ATE (m) | frame error per agent (m / deg) |",
            "|---|---|---|---|---|---|"]
    for name, r in reports.items():
        for s in r["sweep"]:
            ts = s["trajectories"]
            ates = ", ".join(num(t["ate_optimised_m"], 3) for t in ts)
            mean = sum(t["ate_optimised_m"] for t in ts) / max(len(ts), 1)
            frames = ", ".join("reference" if t["frame_te_m"] is None else f"{num(t['frame_te_m'], 2)} / {num(t['frame_re_deg'], 2)}" for t in ts)
            rows.append(f"| {name} | {s['loop_spacing_m']:g} | {s['loops_held']} ({s['thinned']}) | {ates} | {num(mean, 4)} | {frames} |")
    return "\n".join(rows) + "\n\n" + provenance(reports)


def graph_bench():
    """The pose graph's solver bench (criterion) at 10,000 keyframes."""
    reports = load("graph_bench_*.json")
    if not reports:
        return None
    rows = ["| run | bench (pose_graph_10k) | time (criterion: low / estimate / high, ms) |", "|---|---|---|"]
    for name, r in reports.items():
        for b, e in r["benches"].items():
            rows.append(f"| {name} | {b} | {num(e['low_ms'], 1)} / {num(e['estimate_ms'], 1)} / {num(e['high_ms'], 1)} |")
    return "\n".join(rows) + "\n\n" + provenance(reports)


def swarm_latency():
    """The same swarm with the map off, and on at two thread priorities: scan-to-reply latency
    on the agents, arrival-to-acknowledgement time in the broker, and CPU."""
    reports = load("swarm_latency_*.json")
    if not reports:
        return None
    rows = ["| run | map | loops | latency p50 / p99 (ms) | broker handling p50 / p99 (ms) | broker CPU (ms / keyframe) "
            "| agent CPU (s, mean) | map optimisations (slowest, ms) |", "|---|---|---|---|---|---|---|---|"]
    for name, r in reports.items():
        p = r["processes"]
        agents = [v["cpu_s"] for k, v in p.items() if k.startswith("agent_")]
        cpu = 1e3 * p["broker"]["cpu_s"] / max(r["keyframes_stored"], 1)
        m = r["map"]
        mapped = f"{m['optimisations']} ({num(m['max_optimise_ms'], 0)})" if m["optimisations"] else "-"
        rows.append(f"| {name} | {r['map_setting']} | {r['loops_found']} | {num(r['latency_p50_ms'], 0)} / {num(r['latency_p99_ms'], 0)} | "
                    f"{num(r['handle_ms_p50'], 0)} / {num(r['handle_ms_p99'], 0)} | {num(cpu, 1)} | "
                    f"{num(sum(agents) / max(len(agents), 1), 1)} | {mapped} |")
    return "\n".join(rows) + "\n\n" + provenance(reports)


def cpu_nets_bench():
    """The CPU networks' bench (criterion medians) before and after their copies were taken
    out: each figure's runs, in ms."""
    reports = load("bench_cpu_nets.json")
    if not reports:
        return None
    rows = ["| bench | before (ms) | after (ms) |", "|---|---|---|"]
    for r in reports.values():
        for name, before in r["before"].items():
            runs = lambda v: ", ".join(f"{x:.2f}" for x in v)
            rows.append(f"| `{name}` | {runs(before)} | {runs(r['after'][name])} |")
    return "\n".join(rows) + "\n\n" + provenance(reports)


def broker_cost():
    """The same swarm with the broker before and after the CPU networks and the lazy, cached
    search: CPU per keyframe (broker and agents), latency, loops, and the search's time per
    stage (from the broker's stats; the older broker has none)."""
    reports = load("broker_cost_*.json")
    if not reports:
        return None
    rows = ["| run | broker | world | keyframes | loops (between agents) | precision | latency p50 / p99 (ms) "
            "| broker CPU (ms / keyframe) | agent CPU (ms / keyframe) | broker / agent |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    stages = ["| run | head | decode | query keypoints | verify | commit | pre-filter + fetch | decoded (cache hits) / verified |",
              "|---|---|---|---|---|---|---|---|"]
    for name, r in reports.items():
        p, n = r["processes"], max(r["keyframes_stored"], 1)
        agents = sum(v["cpu_s"] for k, v in p.items() if k.startswith("agent_"))
        broker, agent = 1e3 * p["broker"]["cpu_s"] / n, 1e3 * agents / n
        rows.append(f"| {name} | {r['broker']} | {r['world']} | {r['keyframes_stored']} | {r['loops_found']} ({r['loops_between_agents']}) "
                    f"| {num(r['loop_precision'], 3)} | {num(r['latency_p50_ms'], 0)} / {num(r['latency_p99_ms'], 0)} "
                    f"| {num(broker, 1)} | {num(agent, 1)} | {num(broker / agent, 2)} |")
        s = r.get("search")
        if s:
            per = lambda k: num(s[k] / max(s["searches"], 1), 2)
            fetch = (s["prefilter_ms"] + s["fetch_ms"]) / max(s["searches"], 1)
            stages.append(f"| {name} | {per('head_ms')} | {per('decode_ms')} | {per('keypoints_ms')} | {per('verify_ms')} "
                          f"| {per('commit_ms')} | {num(fetch, 2)} | {s['decoded']} ({s['cache_hits']}) / {s['verified']} |")
    return ("\n".join(rows) + "\n\nMean milliseconds per keyframe in each stage of the search (broker stats, `search`):\n\n"
            + "\n".join(stages) + "\n\n" + provenance(reports))


def swarm_tls():
    """The zenoh swarm between network namespaces with and without mutual TLS, in pairs run
    one after the other on the same datasets: what was lost, latency, CPU and network bytes."""
    reports = load("swarm_tls_*.json")
    if not reports:
        return None
    rows = ["| run | link | published / stored / lost | loops (precision) | latency p50 / p99 (ms) | broker CPU (ms / keyframe) "
            "| agent CPU (ms / keyframe) | agent hosts sent / received (bytes) |", "|---|---|---|---|---|---|---|---|"]
    for name, r in reports.items():
        p, n = r["processes"], max(r["keyframes_stored"], 1)
        agents = sum(v["cpu_s"] for k, v in p.items() if k.startswith("agent_"))
        link = "zenoh, mutual TLS + signed" if r["tls"] else "zenoh, signed"
        rows.append(f"| {name} | {link} | {r['keyframes_published']} / {r['keyframes_stored']} / {r['keyframes_lost']} "
                    f"| {r['loops_found']} ({num(r['loop_precision'], 3)}) | {num(r['latency_p50_ms'], 1)} / {num(r['latency_p99_ms'], 1)} "
                    f"| {num(1e3 * p['broker']['cpu_s'] / n, 2)} | {num(1e3 * agents / n, 2)} | {r['wire_bytes_sent']:,} / {r['wire_bytes_received']:,} |")
    return "\n".join(rows) + "\n\n" + provenance(reports)


def query_scale():
    """The broker's query against databases of distinct places (`cargo bench --workspace
    --bench query` with FINDERNET_BENCH_JSON): latency per kind of query, where the time went
    and how the answers compare with the truth."""
    return query_table("query_places*.json")


def query_corners_kept():
    """The same query bench at 1,000 places before and after the prepared DEMs kept their
    classical keypoints, the two executables taking turns."""
    return query_table("query_corners_kept_*.json")


def query_ahead():
    """The query bench at 100,000 places before and after the key index's scan was compiled
    for the machine's vector unit and a search made its later candidates ready two at a
    time, the two executables taking turns."""
    return query_table("query_ahead_*.json")


def query_table(pattern):
    """One row per database size of each query bench report matching `pattern`."""
    reports = load(pattern)
    if not reports:
        return None
    rows = ["| run | places | queries (with a loop / without) | p50 / p99 (ms) | with a loop p50 / p99 | without p50 / p99 "
            "| pre-filter | fetch | head | decode | query keypoints | verify | loops answered within 4 m | answers farther "
            "| key index alone: sketched / plain (us) |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in reports.items():
        for z in r["sizes"]:
            st = z["stage_ms"]
            rows.append(f"| {name} | {z['places']:,} | {z['queries_with_loop']} / {z['queries_without_loop']} "
                        f"| {num(z['p50_ms'], 1)} / {num(z['p99_ms'], 1)} | {num(z['with_loop_p50_ms'], 1)} / {num(z['with_loop_p99_ms'], 1)} "
                        f"| {num(z['without_loop_p50_ms'], 1)} / {num(z['without_loop_p99_ms'], 1)} "
                        f"| {num(st['prefilter_ms'], 2)} | {num(st['fetch_ms'], 2)} | {num(st['head_ms'], 2)} | {num(st['decode_ms'], 2)} "
                        f"| {num(st['keypoints_ms'], 2)} | {num(st['verify_ms'], 2)} | {z['answered_within_4m']} of {z['queries_with_loop']} "
                        f"| {z['answered_farther']} | {num(z['scan_sketched_us'], 0)} / {num(z['scan_plain_us'], 0)} |")
    return "\n".join(rows) + "\n\n" + provenance(reports)


def swarm_scale():
    """Long and large swarms: what was lost, loops, every keyframe's acknowledgement latency
    (overall, first and last minute), the loop replies' latency and the CPU per keyframe."""
    reports = load("swarm_scale_*.json")
    if not reports:
        return None
    rows = ["| run | agents x keyframes/s | world | published / stored / lost | loops (between agents) | precision "
            "| acknowledgement p50 / p99 (ms) | p99 first / last minute (ms) | loop reply p50 / p99 (ms) "
            "| broker CPU (ms / keyframe) | agent CPU (ms / keyframe) |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in reports.items():
        p, n = r["processes"], max(r["keyframes_stored"], 1)
        agents = sum(v["cpu_s"] for k, v in p.items() if k.startswith("agent_"))
        m = r["ack_latency_by_minute"]
        rows.append(f"| {name} | {r['agents']} x {r['rate']:g} | {r['world']} | {r['keyframes_published']} / {r['keyframes_stored']} / {r['keyframes_lost']} "
                    f"| {r['loops_found']} ({r['loops_between_agents']}) | {num(r['loop_precision'], 3)} "
                    f"| {num(r['ack_latency_p50_ms'], 1)} / {num(r['ack_latency_p99_ms'], 1)} | {num(m[0]['p99_ms'], 1)} / {num(m[-1]['p99_ms'], 1)} "
                    f"| {num(r['latency_p50_ms'], 1)} / {num(r['latency_p99_ms'], 1)} "
                    f"| {num(1e3 * p['broker']['cpu_s'] / n, 2)} | {num(1e3 * agents / n, 2)} |")
    return "\n".join(rows) + "\n\n" + provenance(reports)


def soak_probe():
    """Soaks at 16 agents x 2 keyframes/s into one broker: what was lost, latency overall,
    in the first and last windows and per minute, and where the broker's time went (mean ms
    per search)."""
    reports = load("soak_32kfs_*.json")
    if not reports:
        return None
    rows = ["| run | agents' clocks (smallest phase gap, ms) | made / stored / lost | keyframes/s | duplicates | loops | keyframes with a loop, minutes 1-5 "
            "| latency p50 / p99 (ms) | p99 first / last window (ms) | p99 per minute (ms) "
            "| broker CPU (ms / keyframe) | head / decode / keypoints / verify (ms) | map: nodes, loops held, last optimisation (ms) | broker RSS warm -> end (MiB) |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in reports.items():
        k, b = r["soak"], r["broker"]
        se, n = b["search"], max(b["search"]["searches"], 1)
        minutes = ", ".join(f"{m['p99_ms']:.0f}" for m in k["latency_by_minute"])
        m = b["map"]
        held = f"{m['loops']} ({m['thinned']} thinned)" if "thinned" in m else f"{m['loops']}"
        graph = f"{m['nodes']}, {held}, {m['last_optimise_ms']:.0f}" if m.get("optimisations") else "off"
        # Reports from before the soak measured phases and loop shares have neither.
        clocks = (f"{'spread' if k['stagger'] else 'in step'} ({num(k['phase_min_gap_ms'], 0)})" if "phase_min_gap_ms" in k else "-")
        share = ", ".join(num(v, 2) for v in k.get("loop_share_by_minute", [])[:5]) or "-"
        rows.append(f"| {name} | {clocks} | {k['keyframes_made']} / {k['keyframes_stored']} / {k['keyframes_lost']} | {num(k['throughput_kf_per_s'], 1)} "
                    f"| {b['duplicates']} | {k['loops_found']} | {share} | {num(k['latency_p50_ms'], 0)} / {num(k['latency_p99_ms'], 0)} "
                    f"| {num(k['latency_p99_first_ms'], 0)} / {num(k['latency_p99_last_ms'], 0)} ({num(k['latency_window_s'], 0)} s) | {minutes} "
                    f"| {num(1e3 * b['usage']['cpu_s'] / max(b['stored'], 1), 1)} "
                    f"| {num(se['head_ms'] / n, 1)} / {num(se['decode_ms'] / n, 1)} / {num(se['keypoints_ms'] / n, 1)} / {num(se['verify_ms'] / n, 1)} "
                    f"| {graph} | {num(k['broker_rss_warm_mib'], 0)} -> {num(k['broker_rss_end_mib'], 0)} |")
    return "\n".join(rows) + "\n\n" + provenance(reports)


def parts(k, who):
    """A soak's p99 of the agents' or the broker's part of the latency in its first and last
    windows; reports from before the split have neither."""
    first, last = k.get(f"{who}_part_p99_first_ms"), k.get(f"{who}_part_p99_last_ms")
    return "-" if first is None else f"{num(first, 0)} / {num(last, 0)}"


def soak_cpu():
    """Soaks whose orchestrator sampled CPU (every process's and the machine's, /proc): the
    broker's CPU per keyframe in the first and last windows, its cores and the machine's per
    minute, the hypervisor's steal, the latency windows with the acknowledgements that
    overlapped heavy steal set apart, and the windows' p99 of the agents' and the broker's
    parts of the latency."""
    reports = {n: r for n, r in load("soak_32kfs_*.json").items() if "cpu_by_minute" in r["soak"]}
    if not reports:
        return None
    rows = ["| run | broker CPU per keyframe, first / last window (ms) | broker cores per minute (min-max from minute 5) | machine busy per minute (%) "
            "| heavy steal (s) / acknowledgements it touched | p99 first / last window (ms) | the same without those acknowledgements (ms) "
            "| agents' part p99, first / last (ms) | broker's part p99, first / last (ms) |",
            "|---|---|---|---|---|---|---|---|---|"]
    for name, r in reports.items():
        k = r["soak"]
        minutes = k["cpu_by_minute"]
        later = [m["broker_cores"] for m in minutes[5:]] or [m["broker_cores"] for m in minutes]
        busy = [m["machine_busy_pct"] for m in minutes]
        rows.append(f"| {name} | {num(k['broker_ms_per_keyframe_first'], 1)} / {num(k['broker_ms_per_keyframe_last'], 1)} "
                    f"| {num(min(later), 2)}-{num(max(later), 2)} | {num(min(busy), 0)}-{num(max(busy), 0)} "
                    f"| {num(k['heavy_steal_s'], 0)} / {k['acks_during_heavy_steal']} "
                    f"| {num(k['latency_p99_first_ms'], 0)} / {num(k['latency_p99_last_ms'], 0)} "
                    f"| {num(k['latency_p99_first_no_steal_ms'], 0)} / {num(k['latency_p99_last_no_steal_ms'], 0)} "
                    f"| {parts(k, 'agent')} | {parts(k, 'broker')} |")
    return "\n".join(rows) + "\n\n" + provenance(reports)


def shard_scale():
    """The same swarm into 1, 2 and 3 broker shards on this machine's two cores (and one run
    with a shard killed): what was lost, loops, latency and the CPU summed over the shards."""
    reports = load("swarm_shards_*.json")
    if not reports:
        return None
    rows = ["| run | brokers | agents x keyframes/s | published / stored / lost (unacknowledged) | loops (between agents) | precision "
            "| acknowledgement p50 / p99 (ms) | p99 first / last minute (ms) | loop reply p50 / p99 (ms) "
            "| broker CPU, all shards (ms / keyframe) | agent CPU (ms / keyframe) |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in reports.items():
        p, n = r["processes"], max(r["keyframes_stored"], 1)
        agents = sum(v["cpu_s"] for k, v in p.items() if k.startswith("agent_"))
        m = r["ack_latency_by_minute"]
        brokers = f"{r['brokers']}" + (f", shard {r['killed_shard'][0]} killed at {r['killed_shard'][1]:g} s" if r.get("killed_shard") else "")
        rows.append(f"| {name} | {brokers} | {r['agents']} x {r['rate']:g} | {r['keyframes_published']} / {r['keyframes_stored']} / {r['keyframes_lost']} ({r['keyframes_unacknowledged']}) "
                    f"| {r['loops_found']} ({r['loops_between_agents']}) | {num(r['loop_precision'], 3)} "
                    f"| {num(r['ack_latency_p50_ms'], 1)} / {num(r['ack_latency_p99_ms'], 1)} | {num(m[0]['p99_ms'], 1)} / {num(m[-1]['p99_ms'], 1)} "
                    f"| {num(r['latency_p50_ms'], 1)} / {num(r['latency_p99_ms'], 1)} "
                    f"| {num(1e3 * p['broker']['cpu_s'] / n, 2)} | {num(1e3 * agents / n, 2)} |")
    return "\n".join(rows) + "\n\n" + provenance(reports)


def soak_shards():
    """Soaks into broker shards: what was lost, latency overall, in the first and last five
    minutes and per minute, each shard's CPU and memory, and the map's size."""
    reports = load("soak_shards_*.json")
    if not reports:
        return None
    rows = ["| run | made / stored / lost | keyframes/s | loops | latency p50 / p99 (ms) | p99 first / last 5 min (ms) | p99 per minute (ms) "
            "| CPU per shard (s) | broker CPU, summed (ms / keyframe) | RSS per shard at end (MiB) | map: nodes, last optimisation (ms) |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in reports.items():
        k, b = r["soak"], r["brokers"]
        minutes = ", ".join(f"{m['p99_ms']:.0f}" for m in k["latency_by_minute"])
        cpu = [v["usage"]["cpu_s"] for v in b.values()]
        rss = " / ".join(f"{v['usage']['peak_rss_mib']:.0f}" for v in b.values())
        m = b["shard_0"]["map"]
        rows.append(f"| {name} | {k['keyframes_made']} / {k['keyframes_stored']} / {k['keyframes_lost']} | {num(k['throughput_kf_per_s'], 1)} | {k['loops_found']} "
                    f"| {num(k['latency_p50_ms'], 0)} / {num(k['latency_p99_ms'], 0)} | {num(k['latency_p99_first_ms'], 0)} / {num(k['latency_p99_last_ms'], 0)} | {minutes} "
                    f"| {' / '.join(str(round(c)) for c in cpu)} | {num(1e3 * sum(cpu) / max(k['keyframes_stored'], 1), 1)} "
                    f"| {rss} | {m['nodes']}, {m['last_optimise_ms']:.0f} |")
    return "\n".join(rows) + "\n\n" + provenance(reports)


def soak_faults():
    """Soaks with the machine sampled beside them (`scripts/proc_sampler.py`): where the
    replayed scans were read from, the broker's and the agents' page faults a second, the
    TLB shootdowns between the cores, the machine's user, system and steal shares and its
    disk reads, and the latency windows."""
    reports = {n: r for n, r in load("soak_32kfs_*.json").items() if "sampler" in r}
    if not reports:
        return None
    rows = ["| run | scans read from | allocator | loops filed | agents' / broker's minor faults per s | TLB shootdowns per s | user / system / steal (%) | disk reads (KiB/s) "
            "| agents' cores (mean) | broker CPU (ms / keyframe) | latency p50 / p99 (ms) | p99 first / last window (ms) |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in reports.items():
        k, b, f, how = r["soak"], r["broker"], r["sampler"], r["setup"]
        agents = sum(m["agents_cores"] for m in k["cpu_by_minute"]) / max(len(k["cpu_by_minute"]), 1)
        rows.append(f"| {name} | {how['scans']} | {how['allocator']} | {how['loops_filed']} "
                    f"| {num(f['agents_minor_faults_per_s'], 0)} / {num(f['broker_minor_faults_per_s'], 0)} "
                    f"| {num(f['tlb_shootdowns_per_s'], 0)} | {num(f['user_pct'], 1)} / {num(f['system_pct'], 1)} / {num(f['steal_pct'], 1)} | {num(f['disk_read_kib_per_s'], 0)} "
                    f"| {num(agents, 2)} | {num(1e3 * b['usage']['cpu_s'] / max(b['stored'], 1), 1)} "
                    f"| {num(k['latency_p50_ms'], 0)} / {num(k['latency_p99_ms'], 0)} "
                    f"| {num(k['latency_p99_first_ms'], 0)} / {num(k['latency_p99_last_ms'], 0)} ({num(k['latency_window_s'], 0)} s) |")
    return "\n".join(rows) + "\n\n" + provenance(reports)


# The development world 5 with every realism factor on, then with one factor off at a time
# (`scripts/factor_ablation.sh`): report stems and row labels.
FACTOR_ROWS = [
    ("factor_luf5_all", "every factor on"),
    ("factor_luf5_no_geometry", "without geometry"),
    ("factor_luf5_no_dynamics", "without dynamics"),
    ("factor_luf5_no_aliasing", "without aliasing"),
    ("factor_luf5_no_sensor", "without sensor"),
    ("factor_luf5_no_motion", "without motion"),
]


def factor_reports():
    reps = load("factor_luf5_*.json")
    return [(reps[k], label) for k, label in FACTOR_ROWS if k in reps], reps


def method_cells(r, methods, cell):
    """One cell per method of report `r`: the model's figures (key None) or a peer's, "-" when
    the report lacks it."""
    cells = []
    for key, _ in methods:
        m = r if key is None else r["baselines"].get(key)
        cells.append("-" if m is None else cell(m))
    return cells


def factors_detection():
    """Loop detection on world 5 with each realism factor off in turn: AP-FN and recall@1 of
    the model and every peer, on the same frames and labels."""
    rows, reps = factor_reports()
    if not rows:
        return None
    methods = [(None, "findernet"), ("scancontext_canonical", "Scan Context, canonical"),
               ("scancontext", "Scan Context, reference"), ("map_closures", "MapClosures")]
    head = ("| world 5 | frames | revisit queries | " + " | ".join(f"{n} AP-FN / R@1" for _, n in methods)
            + " | findernet recall@10 |\n|---|---|---|" + "---|" * (len(methods) + 1) + "\n")
    body = []
    for r, label in rows:
        cells = method_cells(r, methods, lambda m: f"{num(m['ap_fn'])} / {num(m.get('recall_at_1'))}")
        body.append(f"| {label} | {r['frames']} | {r['queries_with_loop']} | " + " | ".join(cells)
                    + f" | {num(r.get('recall_at_k'))} |")
    return head + "\n".join(body) + "\n\n" + provenance(reps)


def factors_closure():
    """Loop closure on world 5 with each realism factor off in turn: success and TE median of
    the model from keyframes and of ICP on the raw clouds."""
    rows, reps = factor_reports()
    rows = [(r, label) for r, label in rows if "success_rate" in r]
    if not rows:
        return None
    methods = [(None, "findernet, keyframes"), ("icp_from_scancontext_yaw", "ICP from Scan Context's yaw"),
               ("icp", "ICP from identity")]
    head = ("| world 5 | pairs | " + " | ".join(f"{n}: success / TE median (m)" for _, n in methods)
            + " |\n|---|---|" + "---|" * len(methods) + "\n")
    body = []
    for r, label in rows:
        cells = method_cells(r, methods, lambda m: f"{pct(m['success_rate'])} % / {num(m['te_median_m'])}")
        body.append(f"| {label} | {r['pairs']} | " + " | ".join(cells) + " |")
    return head + "\n".join(body)


def sim2real():
    """The sim-to-real check (`findernet-sim sim2real --json`): statistics of real KITTI scans
    beside simulated scans at the same poses, one column per set."""
    reports = load("sim2real_*.json")
    if not reports:
        return None
    out = []
    for r in reports.values():
        sets = r["sets"]
        rows = ["| statistic | " + " | ".join(name for name, _ in sets) + " |", "|---|" + "---|" * len(sets)]

        def row(label, f):
            rows.append(f"| {label} | " + " | ".join(f(m) for _, m in sets) + " |")

        row("scans", lambda m: str(m["scans"]))
        row("returns per scan", lambda m: f"{m['points']:.0f}")
        for k, label in [(0, "ring 1 (top)"), (16, "ring 17"), (32, "ring 33"), (48, "ring 49"), (63, "ring 64 (bottom)")]:
            row(f"returns, {label}", lambda m, k=k: f"{m['per_ring'][k]:.0f}" if k < len(m["per_ring"]) else "-")
        row("median range (m)", lambda m: f"{m['range_median_m']:.1f}")
        row("returns beyond 40 m", lambda m: f"{100 * m['beyond_40m']:.1f} %")
        row("occupied DEM cells (of 16384)", lambda m: f"{m['dem_occupied']:.0f}")
        for b, label in enumerate(["0-0.5 m", "0.5-1 m", "1-2 m", "2-4 m", "4-8 m", "> 8 m"]):
            row(f"DEM cells {label}", lambda m, b=b: f"{100 * m['dem_height_share'][b]:.1f} %")
        row("ground-plane residual (m)", lambda m: f"{m['ground_residual_m']:.3f}")
        out.append("\n".join(rows))
    return "\n\n".join(out) + "\n\n" + provenance(reports)


def revisit_change():
    """The dynamics factor's sim-to-real check (`scripts/peers/sim2real_change.py`): the
    structure F-score of pairs moments apart and of revisits, real KITTI 00 against the
    simulated car along the same poses with and without dynamics."""
    reports = load("revisit_change_*.json")
    if not reports:
        return None
    names = {"kitti": "real KITTI 00", "all": "simulated, every factor on", "no_dynamics": "simulated, dynamics off"}
    head = ("| frames 0-2999 | pairs moments apart | F-score, moments apart | revisits | F-score, revisits "
            "| frames apart (revisits, median) | lost between visits |\n|---|---|---|---|---|---|---|\n")
    body = []
    for r in reports.values():
        for name, m in r["sets"].items():
            a, v = m["moments_apart"], m["revisit"]
            f = lambda k: f"{num(k['f_median'])} ({num(k['f_quartiles'][0])}-{num(k['f_quartiles'][1])})"
            body.append(f"| {names.get(name, name)} | {a['pairs']} | {f(a)} | {v['pairs']} | {f(v)} "
                        f"| {v.get('frames_apart_median', 0):.0f} | {pct(m['revisit_loss'])} % |")
    return head + "\n".join(body) + "\n\n" + provenance(reports)


def aliasing():
    """The aliasing factor's sim-to-real check (`scripts/peers/sim2real_aliasing.py`): how
    far each place's best look-alike lies, against the place itself a step on, real KITTI 00
    against the simulated car along the same poses with and without aliasing."""
    reports = load("aliasing_*.json")
    if not reports:
        return None
    names = {"kitti": "real KITTI 00", "all": "simulated, every factor on", "no_aliasing": "simulated, aliasing off",
             "aliasing_x2": "simulated, aliasing at twice its shares"}
    head = ("| frames 0-2999 | queries | d_self (median) | d_look-alike (median) | look-alike / self, quartiles "
            "| look-alike within 2x | within 3x | revisits beaten by a look-alike |\n|---|---|---|---|---|---|---|---|\n")
    body = []
    for r in reports.values():
        for name, m in r["sets"].items():
            q = m["ratio_quartiles"]
            w = m["lookalike_within"]
            body.append(f"| {names.get(name, name)} | {m['queries']} | {num(m['d_self_median'])} "
                        f"| {num(m['d_impostor_median'])} | {q[1]:.2f} ({q[0]:.2f}-{q[2]:.2f}) | {pct(w['2'])} % "
                        f"| {pct(w['3'])} % | {pct(m['revisits_beaten_by_impostor'])} % of {m['revisits']} |")
    return head + "\n".join(body) + "\n\n" + provenance(reports)


def sc_port():
    """Scan Context in the sensor frame with the Python port's differences from the C++ one
    at a time (`cargo run --example scancontext_port`), on the same frames and labels."""
    reports = load("sc_port_*.json")
    if not reports:
        return None
    names = {"reference": "the reference C++", "voxels": "+ 0.5 m voxels only",
             "far_in_last_ring": "+ points beyond 80 m in the last ring only",
             "heights_from_zero": "+ heights below zero read as empty only", "python_port": "all three: the Python port"}
    head = "| sequence | Scan Context, sensor frame | AP-FP | AP-FN | recall@1 | AP-Pairs |\n|---|---|---|---|---|---|\n"
    body = []
    for r in reports.values():
        for key in sorted(r["variants"], key=lambda k: list(names).index(k) if k in names else len(names)):
            m = r["variants"][key]
            body.append(f"| {seq_name(r)} | {names.get(key, key)} | {num(m['ap_fp'])} | {num(m['ap_fn'])} "
                        f"| {num(m.get('recall_at_1'))} | {num(m.get('ap_pairs'))} |")
    return head + "\n".join(body) + "\n\n" + provenance(reports)


def rerank_depth():
    """The pre-filter's depth K (candidates the learned distance re-ranks) and the
    calibration of the distances across queries, swept on the development world 5."""
    reps = load("dev_luf5_rerank_*.json")
    if not reps:
        return None
    order = lambda r: (r["protocol"].get("calibration", "none") != "none", r["protocol"]["k"])
    head = ("| K | calibration | AP-FP | AP-FN | recall@1 | AP-Pairs | recall@10: key / re-ranked | recall of the K "
            "| ms / query |\n|---|---|---|---|---|---|---|---|---|\n")
    body = "".join(
        f"| {r['protocol']['k']} | {r['protocol'].get('calibration', 'none')} | {num(r['ap_fp'])} | {num(r['ap_fn'])} "
        f"| {num(r['recall_at_1'])} | {num(r['ap_pairs'])} | {num(r['key_recall_at_10'])} / "
        f"{num(r['reranked_recall_at_10'])} | {num(r['recall_at_k'])} | {num(r['ms_per_query'], 1)} |\n"
        for r in sorted(reps.values(), key=order))
    return head + body + "\n" + provenance(reps)


def dev_car():
    """The car family's development run (simulated KITTI 02): a model trained on the other
    non-test KITTI trajectories against the shipped model and Scan Context, at each K."""
    reps = load("dev_k02_*.json")
    if not reps:
        return None
    head = ("| run | method | K | calibration | AP-FP | AP-FN | recall@1 | AP-Pairs | recall@10: key / re-ranked "
            "| recall of the K |\n|---|---|---|---|---|---|---|---|---|---|\n")
    body = []
    peers = [("scancontext_canonical", "Scan Context on our canonical frame"),
             ("scancontext_python", "Scan Context, the authors' Python port")]
    for name, r in reps.items():
        k, cal = r["protocol"]["k"], r["protocol"].get("calibration", "none")
        for key, label in [(None, model_label(r, "findernet{model}"))] + peers:
            m = r if key is None else r.get("baselines", {}).get(key)
            if m is None:
                continue
            body.append(f"| {name} | {label} | {k} | {cal if key is None else '-'} | {num(m['ap_fp'])} "
                        f"| {num(m['ap_fn'])} | {num(m['recall_at_1'])} | {num(m.get('ap_pairs'))} | "
                        + " | ".join(retrieval_recalls(m, r)) + " |")
    return head + "\n".join(body) + "\n\n" + provenance(reps)


def closure_yaw():
    """The loop closure's yaw search swept on the development world 5 (every 2nd true loop,
    from keyframes): DYT hypotheses and the fan of extra yaws around its estimate, the dense
    translation search (its correlation) and the window of what each DEM saw."""
    reps = load("dev_luf5_closure_*.json")
    if not reps:
        return None
    def dense(r):
        c = r["closure_protocol"].get("correlation", {})
        return (c.get("max_shift_m", 0.0), -c.get("min_score", 0.0), c.get("peaks", 1), c.get("statistic", "phase"))
    def window(r):
        w = r["closure_protocol"].get("se2") or {}
        parts = ([f"disc {w['window_radius_cells']:g} cells"] if w.get("window_radius_cells", 0) > 0 else []) + (
            ["square"] if w.get("window_square") else [])
        return ", ".join(parts) or "none"
    def order(r):
        y = r["closure_protocol"]["yaw_search"]
        return (window(r) != "none", dense(r)[3] != "phase", dense(r)[0] > 0, y.get("spectral_peaks", 0),
                y["yaw_hypotheses"], y["yaw_fan_steps"], y["yaw_fan_deg"], dense(r))
    head = ("| yaw hypotheses | fan | spectral peaks | tries per pair | dense search: up to (m), from a score of, peaks, correlation "
            "| window | success | TE median (m) | RE median (deg) | registered | ms / pair |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|\n")
    rows = []
    for r in sorted(reps.values(), key=order):
        y = r["closure_protocol"]["yaw_search"]
        p, h, f, d = y.get("spectral_peaks", 0), y["yaw_hypotheses"], y["yaw_fan_steps"], y["yaw_fan_deg"]
        fan = f"{f} x {d:g} deg" if f else "none"
        tries = f"{h + 2 * f}" + (f" + up to {2 * p}" if p else "")
        shift, score, peaks, stat = dense(r)
        stat = {"phase": "phase", "masked_ncc": "masked NCC"}.get(stat, stat)
        reach = f"{shift:g}, {-score:g}, {peaks}, {stat}" if shift > 0 else "off"
        rows.append(f"| {h} | {fan} | {p} | {tries} | {reach} | {window(r)} | {pct(r['success_rate'])} % "
                    f"| {num(r.get('te_median_m'))} | {num(r.get('re_median_deg'))} | {r['registered']} / {r['pairs']} "
                    f"| {num(r['ms_per_pair'], 1)} |")
    return head + "\n".join(rows) + "\n\n" + provenance(reps)


def real_scans():
    """The real revisits of `kitti_loop_pairs` registered from keyframes against their
    ICP-refined transforms, each revisit's learned distance against those of its scans to
    every unrelated real scan, and the keyframe sizes of the real KITTI scans
    (`scripts/real_scans.py`)."""
    reps = load("real_scans_*.json")
    if not reps:
        return None
    head = ("| run | model | yaw search | revisit | registered | TE (m) | RE (deg) | within the line | "
            "DYT yaw (deg) | distance | closest unrelated | below every unrelated | keyframes (bytes, largest) |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|\n")
    rows = []
    for name, r in reps.items():
        for v in r["revisits"]:
            g = v["registration"]
            y = g["yaw_search"]
            search = f"fan {y['fan_steps']} x {y['fan_deg']:g} deg" + (
                f", {y['spectral_peaks']} spectral" if y.get("spectral_peaks") else "")
            lim = v["limits"]
            reg = "yes" if g["registered"] else f"no ({g.get('reason', '?').split(':')[0]})"
            rows.append(f"| {name} | {r['model']} | {search} | {v['name']} | {reg} | {num(g.get('te_m'))} "
                        f"| {num(g.get('re_deg'))} | {'yes' if v['within_limits'] else 'no'} "
                        f"({lim['te_m']:g} m / {lim['re_deg']:g} deg) | {num(g['dyt_yaw_deg'], 1)} "
                        f"| {num(g['distance'])} | {num(v['closest_unrelated_distance'])} "
                        f"| {'yes' if v['below_every_unrelated'] else 'no'} | {r['kitti_keyframe_bytes_max']} |")
    return head + "\n".join(rows) + "\n\n" + provenance(reps)


def keyframe_sizes():
    """The real KITTI scans' keyframes by bit width and coder (`scripts/keyframe_sizes.py`):
    the whole message as sent, and the mean payload each coder gives."""
    reps = load("keyframe_sizes_*.json")
    if not reps:
        return None
    head = ("| model | bits | scans | largest message (bytes) | mean message | mean payload: context coder "
            "| zstd | zstd, row delta | context coder used |\n|---|---|---|---|---|---|---|---|---|\n")
    rows = []
    for r in reps.values():
        for w in r["widths"]:
            for group, g in w["groups"].items():
                m = g["summary"]
                p = m["payload_mean"]
                rows.append(f"| {r['model']} | {w['bits']} | {group} ({m['scans']}) | {m['bytes_max']} "
                            f"| {m['bytes_mean']:.0f} | {p['context']:.0f} | {p['zstd']:.0f} | {p['zstd_row_delta']:.0f} "
                            f"| {m['coder_used']['context']} of {m['scans']} |")
    return head + "\n".join(rows) + "\n\n" + provenance(reps)


TABLES = {"keyframe_sizes": keyframe_sizes, "bev_recall": bev_recall, "bev_registration": bev_registration, "bev_registration_offset": bev_registration_offset, "bev_ap": bev_ap, "bev_val_sweep": bev_val_sweep, "eval_place": eval_place, "eval_closure": eval_closure, "swarm_map": swarm_map, "loop_spacing": loop_spacing, "graph_bench": graph_bench, "swarm_latency": swarm_latency, "cpu_nets_bench": cpu_nets_bench, "broker_cost": broker_cost, "swarm_tls": swarm_tls, "query_scale": query_scale, "query_corners_kept": query_corners_kept, "query_ahead": query_ahead, "swarm_scale": swarm_scale, "soak_probe": soak_probe, "soak_cpu": soak_cpu, "soak_faults": soak_faults, "shard_scale": shard_scale, "soak_shards": soak_shards, "factors_detection": factors_detection, "factors_closure": factors_closure, "sim2real": sim2real, "revisit_change": revisit_change, "aliasing": aliasing, "sc_port": sc_port, "rerank_depth": rerank_depth, "dev_car": dev_car, "closure_yaw": closure_yaw, "real_scans": real_scans, "bev_val_spectral": bev_val_spectral, "bev_val_search": bev_val_search, "bev_val_spectral2": bev_val_spectral2,
          "bev_val_models": lambda: bev_val_settings("bev_val_models", "FINDERNET_SEARCH_SETTINGS='shipped: k64:--model=runs/bev_k64' FINDERNET_SWEEP_FLAGS='--pair-step 4' scripts/bev_search_sweep.sh runs/bev_val_models docs/results/bev_val_models.json"),
          "bev_val_corr": bev_val_corr,
          "bev_val_window": lambda: bev_val_settings("bev_val_window", "FINDERNET_SEARCH_SETTINGS='w4:--register-set=se2.window_radius_cells=62.5 w4p3:...,--register-set=correlation.peaks=3 w8:...,--register-set=se2.window_margin_cells=8 ncc:--register-set=correlation.statistic=\"masked_ncc\" nccw:...,--register-set=se2.window_radius_cells=62.5' FINDERNET_SWEEP_FLAGS='--pair-step 4 --positive-radius 8 --no-same-pass' scripts/bev_search_sweep.sh runs/bev_val_window docs/results/bev_val_window.json", "base: the c04 runs of bev_val_corr, the same defaults; one setting after the other, the masked NCC's beside the test evaluations, which changes the times only"),
          "bev_val_window12": lambda: bev_val_settings("bev_val_window12", "FINDERNET_SEARCH_SETTINGS='base: w4:--register-set=se2.window_radius_cells=62.5 w4p3:...,--register-set=correlation.peaks=3' FINDERNET_SWEEP_FLAGS='--pair-step 4 --positive-radius 12 --no-same-pass' scripts/bev_search_sweep.sh runs/bev_val_window12 docs/results/bev_val_window12.json", "one setting after the other; a release build ran beside w4p3, which changes the times only"),
          "bev_val_choose": lambda: bev_val_settings("bev_val_choose", "FINDERNET_SEARCH_SETTINGS='base: ov:--choose=overlap' FINDERNET_SWEEP_FLAGS='--pair-step 0' scripts/bev_search_sweep.sh runs/bev_val_choose docs/results/bev_val_choose.json"),
          "bev_val_reg8": lambda: bev_val_settings("bev_val_reg8", "FINDERNET_SEARCH_SETTINGS='base: s15:--register-set=keypoints.smooth_sigma=1.5 kp800:--register-set=keypoints.max_keypoints=800' FINDERNET_SWEEP_FLAGS='--pair-step 4 --positive-radius 8 --no-same-pass' scripts/bev_search_sweep.sh runs/bev_val_reg8 docs/results/bev_val_reg8.json")}


def main():
    check = "--check" in sys.argv
    docs = {path: path.read_text() for path in DOCS}
    stale = []
    for name, make in TABLES.items():
        table = make()
        if table is None:
            continue
        pattern = re.compile(rf"(<!-- table:{name} -->\n).*?(<!-- /table:{name} -->)", re.S)
        path = next((p for p, text in docs.items() if pattern.search(text)), None)
        if path is None:
            print(f"## {name}\n{table}\n")
            continue
        new = pattern.sub(lambda m: m.group(1) + table + "\n" + m.group(2), docs[path])
        if new != docs[path]:
            stale.append(name)
        docs[path] = new
    if check:
        if stale:
            print("out of date:", ", ".join(stale))
            sys.exit(1)
        return
    for path, text in docs.items():
        if text != path.read_text():
            path.write_text(text)
    print("tables written:", ", ".join(stale) or "none changed")


if __name__ == "__main__":
    main()
