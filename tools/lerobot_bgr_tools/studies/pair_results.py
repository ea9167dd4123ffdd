"""Pair variants from different ``benchmarks/ablation.py`` runs by start state: success, the start states only one
of each pair solved, and the exact sign test on those.

An ablation pairs every variant with its first; a variant measured later (a new option, a new head) on the same
checkpoints, env variant and start states is paired here with any variant of an earlier run, without rerunning
it. Runs on other start states or checkpoints are refused (``matched_pairs``); ``a.json+b.json:name`` joins a
variant's runs on disjoint start states::

    python benchmarks/pair_results.py --ref benchmarks/results/ablation/caddy_test_base.json:base \\
        benchmarks/results/ablation/caddy_test_value_heads_skew.json:aware new.json:aware_local
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from lerobot_bgr_tools.benchmark_stats import matched_pairs, sign_test, wilson


def early_first_trigger(episode: dict) -> bool:
    """Whether the episode's first trigger came before the env flagged any failure of its attempt (the env's
    ``failure`` info, e.g. a misgrasp or a blocked handle): a cut attempt that had not failed, as far as the env can
    tell. An upper bound on cutting good attempts, as an attempt can fail in ways the env does not flag."""
    triggers, onset = episode.get("trigger_steps") or [], episode.get("first_failure_step")
    return bool(triggers) and (onset is None or triggers[0] < onset)


def paired_early_triggers(a: list[list[dict]], b: list[list[dict]]) -> dict:
    """Start states where only ``a`` / only ``b`` made an early first trigger (:func:`early_first_trigger`), and
    the exact sign test on those; the runs must share models and start states (checked by ``matched_pairs``)."""
    ea = {(m, e["seed"]): early_first_trigger(e) for m, eps in enumerate(a) for e in eps}
    eb = {(m, e["seed"]): early_first_trigger(e) for m, eps in enumerate(b) for e in eps}
    only_a, only_b = sum(ea[k] and not eb[k] for k in ea), sum(eb[k] and not ea[k] for k in ea)
    return {"only_a": only_a, "only_b": only_b, "sign_test_p": sign_test(only_a, only_b)}


def load_variant(spec: str) -> tuple[str, dict, list[list[dict]]]:
    """``file.json:variant`` -> (label, the run's header, that variant's episodes ``[model][episode]``).

    ``a.json+b.json:variant`` joins one variant's runs on disjoint start states (e.g. 400000-400031 and
    400032-400063) into one; they must agree in env, preset, model seeds and the variant's settings."""
    paths, sep, name = spec.rpartition(":")
    if not sep or not paths:
        raise ValueError(f"{spec!r}: expected <ablation json>[+<ablation json>...]:<variant name>")
    header, variant, joined = None, None, None
    for path in paths.split("+"):
        run = json.loads(Path(path).read_text())
        if name not in run.get("episodes", {}):
            raise ValueError(f"{path} has no variant {name!r} (it has: {', '.join(run.get('episodes', {}))})")
        head = {k: run.get(k) for k in ("env", "preset", "model_seeds")}
        settings = run.get("variants", {}).get(name)
        eps = run["episodes"][name]
        if joined is None:
            header, variant, joined = head, settings, [list(model) for model in eps]
            continue
        if head != header or settings != variant:
            raise ValueError(f"{path}: {name!r} differs from the first part in env, preset, models or settings")
        for have, more in zip(joined, eps, strict=True):
            if overlap := {e["seed"] for e in have} & {e["seed"] for e in more}:
                raise ValueError(f"{path}: start states {sorted(overlap)} are already in an earlier part")
            have.extend(more)
    return name, header, joined


def pair_table(ref: str, others: list[str]) -> tuple[list[dict], str]:
    """Rows (one per variant, the reference first) and the markdown table of them."""
    ref_name, ref_head, ref_eps = load_variant(ref)
    rows = []
    for spec in [ref, *others]:
        name, head, eps = load_variant(spec)
        if head["env"] != ref_head["env"]:
            raise ValueError(f"{spec} is on {head['env']}, the reference on {ref_head['env']}")
        flat = [e for model in eps for e in model]
        row = {
            "variant": name,
            "source": spec.rpartition(":")[0].split("+"),
            "success": float(np.mean([e["success"] for e in flat])),
            "recoveries": float(np.mean([e["recoveries"] for e in flat])),
            # solved without a recovery: the first attempt, which a monitor that spares good attempts leaves alone
            "first_attempt_successes": sum(bool(e["success"]) and e["recoveries"] == 0 for e in flat),
            # what the retries bought: episodes solved after at least one recovery, against all recoveries made
            "successes_after_a_recovery": sum(bool(e["success"]) and e["recoveries"] > 0 for e in flat),
            "recoveries_total": int(sum(e["recoveries"] for e in flat)),
            "early_first_triggers": sum(early_first_trigger(e) for e in flat),
            "episodes": len(flat),
        }
        if spec != ref:
            row["vs_ref"] = matched_pairs(eps, ref_eps)
            row["early_first_triggers_vs_ref"] = paired_early_triggers(eps, ref_eps)
        rows.append(row)
    lines = [
        f"{ref_head['env']}, paired with `{ref_name}` by start state",
        "",
        f"| variant | success | only it | only {ref_name} | sign test p | recoveries | solved on the first attempt "
        "| solved after a recovery / recoveries | first trigger before a flagged failure (only it / only ref, p) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        pr = r.get("vs_ref")
        pair = f"{len(pr['only_a'])} | {len(pr['only_b'])} | {pr['sign_test_p']:.3f}" if pr else "– | – | –"
        first = f"{r['first_attempt_successes']} / {r['episodes']}"
        retries = f"{r['successes_after_a_recovery']} / {r['recoveries_total']}"
        early = f"{r['early_first_triggers']}"
        if ep := r.get("early_first_triggers_vs_ref"):
            early += f" ({ep['only_a']} / {ep['only_b']}, {ep['sign_test_p']:.3f})"
        lines.append(
            f"| {r['variant']} | {r['success']:.3f} | {pair} | {r['recoveries']:.2f} | {first} | {retries} | {early} |"
        )
    return rows, "\n".join(lines)


def plot_pairs(rows: list[dict], path: Path, title: str = ""):
    """Success per variant with its 95 % Wilson interval, each bar labelled with its start states won and lost
    against the reference (the first row) and the sign test's p: the table at a glance. Returns the figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [r["variant"] for r in rows]
    rates = [r["success"] for r in rows]
    ci = [wilson(round(r["success"] * r["episodes"]), r["episodes"]) for r in rows]
    err = np.array(
        [
            [rate - lo for rate, (lo, _) in zip(rates, ci, strict=True)],
            [hi - rate for rate, (_, hi) in zip(rates, ci, strict=True)],
        ]
    )
    fig, ax = plt.subplots(figsize=(7, 0.55 * len(rows) + 1.2))
    y = np.arange(len(rows))[::-1]
    ax.barh(y, rates, xerr=err, color=["0.6"] + ["C0"] * (len(rows) - 1), capsize=3)
    for yi, r in zip(y, rows, strict=True):
        pr = r.get("vs_ref")
        label = "reference" if pr is None else f"{len(pr['only_a'])} / {len(pr['only_b'])}, p = {pr['sign_test_p']:.2g}"
        ax.text(1.02, yi, label, va="center", fontsize=8, transform=ax.get_yaxis_transform())
    ax.set_yticks(y, names)
    ax.set_xlim(0, 1)
    ax.set_xlabel(f"success ({rows[0]['episodes']} matched start states, 95 % Wilson interval)")
    ax.set_title(title or f"paired with {names[0]}: start states only it / only {names[0]} solved", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    return fig


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--ref", required=True, help="<ablation json>:<variant> every other is paired with")
    p.add_argument("variants", nargs="+", help="<ablation json>:<variant>")
    p.add_argument("--out", type=Path, default=None, help="write the rows as JSON here")
    p.add_argument("--plot", type=Path, default=None, help="draw the rows as a bar chart here (.png)")
    p.add_argument("--title", default="", help="the chart's title")
    args = p.parse_args()
    try:
        rows, table = pair_table(args.ref, args.variants)
    except ValueError as e:
        raise SystemExit(str(e)) from None
    print(table)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(rows, indent=1))
        print(f"wrote {args.out}")
    if args.plot:
        plot_pairs(rows, args.plot, args.title)
        print(f"wrote {args.plot}")


if __name__ == "__main__":
    main()
