"""Markdown tables of a ``vizcraft materials eval --json`` result (as docs/materials.md quotes them).

Usage::

    vizcraft materials eval --corpus DIR --split heldout --json > eval.json
    python benchmarks/materials_eval_table.py eval.json
    python benchmarks/materials_eval_table.py eval.json --novelty

``--novelty``: instead, per novelty threshold (the percentile of an object's nearest-object
distance among the database objects' own, ``vizcraft.materials.novelty``), how many objects
lie at or above it and the mean exact and class top-1 of the full model and of 1-NN on those
and on the rest (how a threshold is chosen on the dev split).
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


NOVELTY_THRESHOLDS = (50.0, 75.0, 90.0, 95.0, 99.0)


def _mean(rows, method: str, metric: str) -> str:
    vals = [r[method][metric] for r in rows if r[method][metric] is not None]
    return f"{100 * sum(vals) / len(vals):.1f}" if vals else "—"


def novelty_table(result: dict) -> str:
    """Per threshold: objects at or above it, and the full model's and 1-NN's exact and class
    top-1 (%) on them and on the rest, as markdown."""
    rows = [r for r in result["per_object"] if r.get("novelty_percentile") is not None]
    lines = [f"**split `{result['split']}`**, {len(rows)} objects: exact / class top-1 % (full model, 1-NN)", "",
             "| novel at percentile ≥ | novel objects | novel: full | novel: 1-NN | the rest: full | the rest: 1-NN |",
             "|---|---|---|---|---|---|"]
    for t in NOVELTY_THRESHOLDS:
        novel = [r for r in rows if r["novelty_percentile"] >= t]
        rest = [r for r in rows if r["novelty_percentile"] < t]
        cells = [f"{_mean(g, m, 'top1')} / {_mean(g, m, 'class_top1')}" for g in (novel, rest)
                 for m in ("full", "nearest_part")]
        lines.append(f"| {t:g} | {len(novel)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    data = json.loads(open(sys.argv[1]).read())
    print(novelty_table(data) if "--novelty" in sys.argv[2:] else tables(data))
