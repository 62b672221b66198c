"""Markdown tables of a ``vizcraft materials eval --json`` result (as docs/materials.md quotes them).

Usage::

    vizcraft materials eval --corpus DIR --split heldout --json > eval.json
    python benchmarks/materials_eval_table.py eval.json
"""

from __future__ import annotations

import json
import sys

COLUMNS = (("L1 error (0–8)", "error", 1.0), ("colour error (0–3)", "colour_error", 1.0), ("top-1 %", "top1", 100.0),
           ("top-5 %", "top5", 100.0), ("class top-1 %", "class_top1", 100.0), ("class top-3 %", "class_top3", 100.0),
           ("plausibility", "plausibility", 1.0), ("fixations to 90 %", "fixations", 1.0))


def _cell(v: dict, scale: float) -> str:
    if v["mean"] is None or None in v["ci95"]:
        return "—"
    digits = 1 if scale == 100.0 else 3
    return f"{v['mean'] * scale:.{digits}f} [{v['ci95'][0] * scale:.{digits}f}, {v['ci95'][1] * scale:.{digits}f}]"


def tables(result: dict) -> str:
    """The per-method table and the paired full − baseline table, as markdown."""
    bp = result.get("bp_iterations", {})
    lines = [f"**split `{result['split']}`**: {result['objects']} objects, {result['parts_scored']} scored parts, "
             f"BP converged on {result['bp_converged']}/{result['objects']} (iterations median {bp.get('median')}, "
             f"max {bp.get('max')}), {result['seconds']:.0f} s.", "",
             "| method | " + " | ".join(c[0] for c in COLUMNS) + " |", "|---" * (len(COLUMNS) + 1) + "|"]
    for m, row in result["methods"].items():
        lines.append(f"| {m} | " + " | ".join(_cell(row[k], s) for _, k, s in COLUMNS) + " |")
    lines += ["", "full − baseline (paired over objects, 95 % CI):", "",
              "| baseline | " + " | ".join("Δ " + c[0] for c in COLUMNS) + " |", "|---" * (len(COLUMNS) + 1) + "|"]
    for m, row in result["full_minus_baseline"].items():
        lines.append(f"| {m} | " + " | ".join(_cell(row[k], s) for _, k, s in COLUMNS) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    print(tables(json.loads(open(sys.argv[1]).read())))
