#!/usr/bin/env python3
"""Summarise a place-search sweep on the validation split (scripts/bev_search_sweep.sh).

    python3 scripts/bev_search_summary.py RUN_DIR OUT.json

RUN_DIR holds NAME.a/report.json and NAME.b/report.json per setting (the two validation
parts); OUT.json gets, per setting, its eval-bev flags, the search configuration of the
report, and over both parts, plain and rotated: Recall@1, the key's Recall@1, the share of
queries whose candidates hold a positive, the query-weighted mean of the two parts'
median query and search times, and when the pairs were registered the pair-weighted
success, the pairs registered (and of them by the dense translation search) and each part's
TE median of our registration and of its own-pass control;
and each part's provenance.
"""

import json
import pathlib
import sys

from bev_sweep_summary import validation_parts


def registration(variant, key):
    regs = [v.get(key) for v in variant]
    if not all(regs):
        return None
    pairs = sum(g["pairs"] for g in regs)
    return {
        "pairs": pairs,
        "success_rate": sum(g["success_rate"] * g["pairs"] for g in regs) / pairs,
        "registered": sum(g["registered"] for g in regs),
        "by_correlation": sum(g.get("by_correlation", 0) for g in regs),
        "te_median_m_per_part": [g["te_median_m"] for g in regs],
    }


def combine(parts, variant):
    queries = sum(p["queries"] for p in parts)
    mean = lambda key: sum(v[key] * p["queries"] for v, p in zip(variant, parts)) / queries
    out = {
        "queries": queries,
        "recall_at_1": mean("recall_at_1"),
        "key_recall_at_1": mean("key_recall_at_1"),
        "key_recall_at_k": mean("key_recall_at_k"),
        "query_ms_median": mean("query_ms_median"),
        "search_ms_median": mean("search_ms_median"),
    }
    for key in ["registration", "same_pass_registration"]:
        reg = registration(variant, key)
        if reg:
            out[key] = reg
    return out


def setting_flags(run_dir, name, cmd):
    """The setting's own flags: its NAME.flags file, else the search flags of the command."""
    path = pathlib.Path(run_dir) / f"{name}.flags"
    if path.is_file():
        return [f for f in path.read_text().splitlines() if f]
    return [f for f in cmd if f.startswith("--key-turns") or f.startswith("--verify-yaw")]


def main(run_dir, out):
    rows = []
    for name, parts in validation_parts(run_dir):
        cmd = parts[0]["provenance"]["command"].split()
        rows.append({
            "setting": name,
            "flags": setting_flags(run_dir, name, cmd),
            "positive_radius_m": parts[0]["protocol"]["positive_radius"],
            "register": parts[0]["config"]["register"],
            "search": parts[0]["config"]["search"],
            "plain": combine(parts, parts),
            "rotated": combine(parts, [p["rotated"] for p in parts]),
            "provenance": [p["provenance"] for p in parts],
        })
    rows.sort(key=lambda r: (r["search"]["key_turns"], r["search"]["verify_yaw_hypotheses"], r["setting"]))
    pathlib.Path(out).write_text(json.dumps({"search_sweep": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main(*sys.argv[1:3])
