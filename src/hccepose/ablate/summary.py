"""``ablation.json`` and ``ablation.md`` from the per-seed scores an ablation wrote.

Per arm: the evaluator's scores per seed, and per metric (ADD(-S) recall at 0.1 d, BOP19 AR) the mean, the
seeds' standard deviation and the 95 % bootstrap interval over seeds and test instances (:mod:`.stats`). Per
pair of arms of one table block: the paired difference with its interval, the paired tests, and how it stands
to the paper's difference (``holds`` / ``reversed`` / ``noise``). An arm is summarised over the seeds it has;
a pair over the seeds both have.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from hccepose.ablate import stats
from hccepose.ablate.arms import NOT_RUN, PAPER_METRIC, Arm, paper_comparisons, study_arms
from hccepose.ablate.layout import prediction_dir, seed_list
from hccepose.ablate.scoring import METRICS
from hccepose.core.io import atomic_write_text

METRIC_NAMES = {"add_s": "ADD(-S) recall at 0.1 d", "ar": "BOP19 AR"}
#: the metric the verdicts of the README and the tables lead with (the paper's Table 1 is ADD(-S))
PRIMARY = "add_s"


def _seed_scores(scores: dict) -> dict[str, float | None]:
    b, a = scores.get("bop19", {}), scores.get("add_s", {})
    return {"add_s": a.get("recall_0.1d"), "add_s_auc": a.get("auc"), "ar": b.get("AR"),
            "ar_vsd": b.get("AR_VSD"), "ar_mssd": b.get("AR_MSSD"), "ar_mspd": b.get("AR_MSPD")}


def load_arm(out: str | Path, arm: Arm, seeds: list[int]) -> tuple[dict[int, dict], dict[int, dict]]:
    """(seed -> scores, seed -> instance scores) of the seeds whose prediction finished."""
    scores, instances = {}, {}
    for seed in seeds:
        d = prediction_dir(out, arm.network, arm.inference, seed)
        if (d / "instances.json").is_file() and (d / "scores.json").is_file():
            scores[seed] = json.loads((d / "scores.json").read_text())
            instances[seed] = json.loads((d / "instances.json").read_text())
    return scores, instances


def _matrix(instances: dict[int, dict], seeds: list[int], metric: str) -> np.ndarray:
    return np.array([instances[s][metric] for s in seeds], dtype=np.float64)


def summarise_ablation(cfg, plan: dict, replicates: int = stats.REPLICATES) -> dict:  # noqa: ANN001
    """The content of ablation.json (see the module docstring); ``cfg`` is the run's ``AblationConfig`` (its
    ``out``, ``studies``, ``first_seed`` and ``seeds`` are read)."""
    seeds = seed_list(cfg)
    studies: dict[str, Any] = {}
    missing: list[str] = []
    keys_ref: list[str] | None = None
    for study in cfg.studies:
        arms = study_arms((study,))
        loaded = {a.id: load_arm(cfg.out, a, seeds) for a in arms}
        rows = []
        for arm in arms:
            scores, inst = loaded[arm.id]
            missing += [f"{arm.id} seed {s}" for s in seeds if s not in scores]
            for s in inst:
                if keys_ref is None:
                    keys_ref = inst[s]["keys"]
                elif inst[s]["keys"] != keys_ref:
                    raise ValueError(f"{prediction_dir(cfg.out, arm.network, arm.inference, s)}: its test instances "
                                     f"are not those of the other arms (another split or targets?)")
            have = sorted(inst)
            row = {"id": arm.id, "name": arm.name, "factor": arm.factor, "network": arm.network,
                   "inference": arm.inference, "paper": arm.paper, "seeds": have,
                   "per_seed": {str(s): _seed_scores(scores[s]) for s in have}}
            for metric in METRICS:
                row[metric] = stats.summarise(_matrix(inst, have, metric), replicates) if have else None
            rows.append(row)
        comparisons = []
        for a, b in paper_comparisons(arms):
            both = sorted(set(loaded[a.id][1]) & set(loaded[b.id][1]))
            if not both:
                continue
            paper_diff = None if a.paper is None or b.paper is None else round(a.paper - b.paper, 4)
            entry = {"a": a.id, "b": b.id, "factor": a.factor, "seeds": both, "paper_diff": paper_diff}
            same = a.network == b.network and a.inference == b.inference
            for metric in METRICS:
                xa, xb = _matrix(loaded[a.id][1], both, metric), _matrix(loaded[b.id][1], both, metric)
                result = stats.compare(xa, xb, replicates)
                result["verdict"] = "same arm" if same else stats.verdict(result, paper_diff)
                entry[metric] = result
            comparisons.append(entry)
        studies[study] = {"paper_metric": PAPER_METRIC[study], "arms": rows, "comparisons": comparisons,
                          "not_run": [{"name": n, "paper": p, "why": w} for n, p, w in NOT_RUN.get(study, [])]}
    return {"settings": plan["settings"], "iterations": plan["iterations"], "probe": plan.get("probe"),
            "base": plan["base"], "seeds": seeds, "metrics": METRIC_NAMES, "primary_metric": PRIMARY,
            "instances": len(keys_ref or []), "studies": studies, "complete": not missing, "missing": missing,
            "bootstrap": {"replicates": replicates, "level": stats.LEVEL,
                          "resampled": "seeds and test instances, independently (two-way)"}}


def _pct(v: float | None, digits: int = 1) -> str:
    return "–" if v is None or not np.isfinite(v) else f"{100 * v:.{digits}f}"


def _ci(block: dict | None) -> str:
    if not block:
        return "–"
    lo, hi = block["ci95"]
    return f"{_pct(block['mean'])} [{_pct(lo)}, {_pct(hi)}]"


def _p(v: float | None) -> str:
    return "–" if v is None else (f"{v:.3f}" if v >= 0.001 else "<0.001")


def markdown(summary: dict) -> str:
    """Tables shaped like the paper's Table 1 and Table 2, the paper's numbers beside ours (all in %)."""
    s = summary["settings"]
    base = summary["base"]
    if s.get("checkpoints"):
        networks = "given networks (one per seed): " + ", ".join(f"`{c}`" for c in s["checkpoints"])
    else:
        networks = (f"{summary['iterations']} steps per network (recipe {s['recipe']}, network "
                    f"{base.get('preset', 'resnet34')}, input {base.get('input_size') or 'preset'}, levels "
                    f"{base.get('levels') or 'preset'}, batch {base.get('batch_size', 'default')})")
    lines = ["# Ablation", "",
             f"Dataset `{s['dataset']}` object {s['obj_id']}, scored on `{s['split']}` "
             f"({summary['instances']} instances, {'GT boxes' if not s['detections'] else 'detections'}, "
             f"AR {'with' if s['vsd'] else 'without'} VSD); seeds {', '.join(map(str, summary['seeds']))}; "
             f"{networks}.", "",
             "Ours: mean over seeds and test instances [95 % bootstrap interval over both]; ± is the standard "
             "deviation of the seeds' scores. The paper's numbers are on its datasets and scale, so compare "
             "orderings, not values.", ""]
    if not summary["complete"]:
        lines += [f"**Incomplete**: {len(summary['missing'])} arm-seeds missing ({', '.join(summary['missing'][:6])}"
                  f"{', ...' if len(summary['missing']) > 6 else ''}).", ""]
    for study, block in summary["studies"].items():
        lines += [f"## {study} ({block['paper_metric']})", "",
                  "| arm | paper | ours ADD(-S) | ± seeds | ours AR | ± seeds | ADD(-S) per seed |",
                  "|---|---:|---:|---:|---:|---:|---|"]
        for r in block["arms"]:
            paper = "–" if r["paper"] is None else f"{r['paper']:.2f}"
            per_seed = " / ".join(_pct(v["add_s"]) for v in r["per_seed"].values())
            lines.append(f"| {r['name']} | {paper} | {_ci(r['add_s'])} | {_pct((r['add_s'] or {}).get('std_seeds'))} "
                         f"| {_ci(r['ar'])} | {_pct((r['ar'] or {}).get('std_seeds'))} | {per_seed} |")
        for nr in block["not_run"]:
            lines.append(f"| {nr['name']} | {nr['paper']:.2f} | not run: {nr['why']} | | | | |")
        lines += ["", "| a − b | paper | ours ADD(-S) [95 % CI] | p seeds (t) | p instances (Wilcoxon) | verdict "
                  "| ours AR [95 % CI] | verdict |", "|---|---:|---:|---:|---:|---|---:|---|"]
        for c in block["comparisons"]:
            a, b = c["a"].split("/", 1)[1], c["b"].split("/", 1)[1]
            paper = "–" if c["paper_diff"] is None else f"{c['paper_diff']:+.2f}"
            cells = []
            for metric in ("add_s", "ar"):
                m = c[metric]
                cells.append(f"{100 * m['diff']:+.1f} [{100 * m['ci95'][0]:+.1f}, {100 * m['ci95'][1]:+.1f}]")
            lines.append(f"| {a} − {b} | {paper} | {cells[0]} | {_p(c['add_s']['p_seeds_t'])} | "
                         f"{_p(c['add_s']['p_instances_wilcoxon'])} | {c['add_s']['verdict']} | {cells[1]} | "
                         f"{c['ar']['verdict']} |")
        lines.append("")
    lines += ["Verdict: `holds` when our 95 % interval of a − b excludes 0 on the paper's side, `reversed` when "
              "it excludes 0 on the other side, `noise` when it contains 0.", ""]
    return "\n".join(lines)


def write_markdown(summary: dict, path: str | Path) -> Path:
    return atomic_write_text(Path(path), markdown(summary))
