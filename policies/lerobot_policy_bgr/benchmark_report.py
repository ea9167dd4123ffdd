"""results.json, a markdown table and figures for ``lerobot-bgr benchmark``."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from lerobot_bgr.plots import plot_trace  # noqa: E402
from lerobot_bgr.telemetry import StepRecord  # noqa: E402

METHODS = ("base", "interval", "bgr_no_skew", "bgr")
COLORS = {"base": "gray", "interval": "tab:orange", "bgr_no_skew": "tab:cyan", "bgr": "tab:blue"}


def markdown_table(results: dict) -> str:
    lines = ["| task | " + " | ".join(METHODS) + " |", "|---" * (len(METHODS) + 1) + "|"]
    rows = (
        ("success", "{:.2f} ± {:.2f}"),
        ("time_to_success", "{:.0f} ± {:.0f}"),
        ("recoveries", "{:.2f} ± {:.2f}"),
        ("detection_delay", "{:.1f} ± {:.1f}"),
        ("unflagged_triggers", "{:.2f} ± {:.2f}"),
    )
    for metric, fmt in rows:
        for key, per in results.get(metric, {}).items():
            cells = [fmt.format(per[m]["mean"], per[m]["std"]) if per[m]["mean"] is not None else "–" for m in METHODS]
            lines.append(f"| {key} {metric.replace('_', ' ')} | " + " | ".join(cells) + " |")
    any_key = next(iter(results["success"]))
    s = results["success"][any_key]["base"]
    lines.append("")
    lines.append(
        f"mean ± std over {s['n_models']} model seed(s); {s['n_episodes'] // s['n_models']} matched "
        f"start states per model (seeds {s['seeds'][0]}..{s['seeds'][-1]}); time to success counts policy "
        "steps (recovery excluded) and failures as the horizon; detection delay is the steps from the start of a "
        "failure (env info `failure`) to its trigger; unflagged triggers came in attempts where the env flagged no "
        "failure (an upper bound on false triggers: the policy can also stall in ways the env does not flag)."
    )
    return "\n".join(lines)


def write_report(results: dict, traces: dict[str, list[dict]], out: Path) -> None:
    (out / "results.json").write_text(json.dumps(results, indent=1))
    (out / "results.md").write_text(markdown_table(results) + "\n")

    keys = list(results["success"])
    fig, ax = plt.subplots(figsize=(1.8 + 2.2 * len(keys), 3.6))
    width = 0.8 / len(METHODS)
    for i, m in enumerate(METHODS):
        xs = [k + (i - 1.5) * width for k in range(len(keys))]
        ax.bar(
            xs,
            [results["success"][k][m]["mean"] for k in keys],
            width,
            yerr=[results["success"][k][m]["std"] for k in keys],
            label=m,
            color=COLORS[m],
        )
    ax.set_xticks(range(len(keys)), keys)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success rate")
    ax.set_title(f"preset {results['preset']}: matched start states, mean ± std over model seeds")
    ax.legend(fontsize=8, ncol=4, loc="upper center", bbox_to_anchor=(0.5, -0.12))
    fig.tight_layout()
    fig.savefig(out / "success.png", dpi=110)
    plt.close(fig)

    for key, recs in traces.items():
        records = [StepRecord(**r) for r in recs]
        envs = sorted({r.env_index for r in records if r.triggered}) or [0]
        env = envs[0]
        fig, ax = plt.subplots(figsize=(7, 3.4))
        plot_trace(ax, [r for r in records if r.env_index == env], f"{key}, bgr, env {env}: progress test")
        fig.tight_layout()
        fig.savefig(out / f"trace_{key.replace('/', '_')}.png", dpi=110)
        plt.close(fig)

    firsts = {
        k: [e["trigger_steps"][0] for m in results["episodes"][k]["bgr"] for e in m if e["trigger_steps"]] for k in keys
    }
    fig, ax = plt.subplots(figsize=(6, 3.4))
    for k, v in firsts.items():
        if v:
            ax.hist(v, bins=20, alpha=0.6, label=k)
    for env_type, mean_len in results.get("expert_mean_length", {}).items():
        ax.axvline(mean_len, color="k", ls="--", label=f"{env_type} mean expert length")
    ax.set_xlabel("step of the first trigger in an episode")
    ax.set_ylabel("episodes")
    ax.set_title("bgr: when the first recovery is triggered")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "trigger_times.png", dpi=110)
    plt.close(fig)
