"""results.json, a markdown table and figures for ``lerobot-bgr benchmark``."""

from __future__ import annotations

import json
import math
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from lerobot_bgr.plots import plot_trace  # noqa: E402
from lerobot_bgr.telemetry import StepRecord  # noqa: E402
from lerobot_bgr_tools.attempts import (  # noqa: E402
    affordance_outcomes,
    attempt_outcomes,
    caddy_frame_points,
    cut_successes,
    mean_attempt_gap,
)
from lerobot_bgr_tools.benchmark_presets import METHODS  # noqa: E402
from lerobot_bgr_tools.benchmark_stats import matched_pairs, wilson  # noqa: E402

COLORS = {"base": "gray", "interval": "tab:orange", "bgr_no_skew": "tab:cyan", "bgr": "tab:blue"}


def pooled_success(episodes: list[list[dict]]) -> tuple[int, int]:
    """(successes, episodes) of a method over all its model seeds."""
    flat = [e for eps in episodes for e in eps]
    return sum(bool(e["success"]) for e in flat), len(flat)


def paired_cell(per_method: dict, a: str, b: str) -> str:
    """``a`` against ``b`` on matched (model seed, start state) pairs: discordant counts and sign-test p, pooled and
    per model seed (the pre-registered analysis, benchmarks/results/strong/plan.md)."""
    pr = matched_pairs(per_method[a], per_method[b])
    cell = f"`{a}` vs `{b}` {len(pr['only_a'])} / {len(pr['only_b'])} (p = {pr['sign_test_p']:.3g})"
    if len(per_method[a]) > 1:
        per_seed = [matched_pairs([ea], [eb]) for ea, eb in zip(per_method[a], per_method[b], strict=True)]
        cell += (
            " ["
            + "; ".join(f"model {i}: {len(q['only_a'])} / {len(q['only_b'])}" for i, q in enumerate(per_seed))
            + "]"
        )
    return cell


def _n_used(cal: dict) -> int:
    """Rollouts that set a calibrated ratio (results written before ``n_used`` existed: from the minima)."""
    if "n_used" in cal:
        return cal["n_used"]
    return sum(0 < m < math.inf for m in cal.get("per_rollout_min_ratio", []))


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
            label = f" ({lab})" if (lab := below_gate(results, key)) else ""
            lines.append(f"| {key} {metric.replace('_', ' ')}{label} | " + " | ".join(cells) + " |")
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
    for key, per_method in results.get("episodes", {}).items():
        lines += ["", f"{key}, success with its 95 % Wilson interval, all model seeds pooled: " + ", ".join(
            f"`{m}` {k}/{n} [{lo:.2f}, {hi:.2f}]" for m in METHODS if per_method.get(m)
            for k, n in [pooled_success(per_method[m])] for lo, hi in [wilson(k, n)])]  # fmt: skip
        if "base" in per_method:
            cells = [paired_cell(per_method, m, "base") for m in METHODS[1:] if m in per_method]
            lines.append("")
            lines.append(f"{key}, matched start states against `base` (solved only by the method / only by base, "
                         "exact two-sided sign test; per model seed where there are several): "
                         + ", ".join(cells))  # fmt: skip
        if "bgr" in per_method and "bgr_no_skew" in per_method:
            lines += ["", f"{key}, skew: {paired_cell(per_method, 'bgr', 'bgr_no_skew')}"]
        cells = []
        for m in METHODS:
            if per_method.get(m):
                (k1, n1), (k2, n2) = (attempt_outcomes(per_method[m])[part] for part in ("first", "retries"))
                cells.append(f"`{m}` {k1}/{n1} first, {k2}/{n2} retries")
        lines.append("")
        lines.append(f"{key}, attempts that succeeded: " + ", ".join(cells))
        cells = []
        for m in ("bgr_no_skew", "bgr"):
            gap, n = mean_attempt_gap(per_method.get(m, []))
            if gap is not None:
                cells.append(f"`{m}` {gap * 100:.1f} cm ({n} gaps)")
        if cells:
            lines.append("")
            lines.append(f"{key}: mean horizontal distance between consecutive attempts: " + ", ".join(cells))
        if key.startswith("bgr_caddy/"):
            for m in METHODS[1:]:
                if per_method.get(m):
                    cells = [f"{a} {k}/{n}" for a, (k, n) in affordance_outcomes(per_method[m]).items()]
                    lines.append("")
                    lines.append(f"{key}, `{m}` attempts by nearest affordance (successful / all): " + ", ".join(cells))
    for env_type, per_model in results.get("gate", {}).items():
        lines.append("")
        lines.append(f"{env_type}: base-quality gate on held-out start states (lerobot_bgr_tools.base_gate):")
        for seed, g in per_model.items():
            for variant, m in g["variants"].items():
                lines.append(f"- model {seed}, {variant}: " + gate_line(m))
    for env_type, per_model in results.get("calibration", {}).items():
        parts = [
            f"model {seed}: {c['progress_ratio']:.3f}, set by {_n_used(c)} of {c['n_rollouts']} successful base "
            f"rollouts of {len(c['seeds'])} (seeds {c['seeds'][0]}..{c['seeds'][-1]})"
            + (f"; {c['reason']}" if "reason" in c else "")
            for seed, c in per_model.items()
        ]
        lines.append("")
        lines.append(f"`bgr` / `bgr_no_skew` progress_ratio on {env_type}, calibrated on train: " + "; ".join(parts))
    lines += false_trigger_lines(results)
    return "\n".join(lines)


def realised_false_triggers(results: dict) -> dict[str, dict[str, list[int]]]:
    """Per env: how often the shipped monitor fired on rollouts the base solves (the realised false-trigger rate,
    on start states the calibration did not see), as ``[cut, successes]`` from each source and pooled:

    - ``gate``: the gate's held-out ``train`` successes the calibrated monitor cuts, replayed offline;
    - ``<variant>``: the evaluation's start states the base solved where ``bgr`` first triggered before the
      base's success step (:func:`~lerobot_bgr_tools.attempts.cut_successes`). Under common noise ``bgr`` acts
      as the base until its first trigger, so that trigger is one the monitor made on the base's own rollout.

    Several model seeds are pooled; envs with neither source are left out."""
    out: dict[str, dict[str, list[int]]] = {}
    for env_type, per_model in results.get("gate", {}).items():
        cut = n = 0
        for g in per_model.values():
            m = next(iter(g["variants"].values()))  # every perturbed variant's record replays the same train rollouts
            k = round(m["success"] * m["train_episodes"])
            cut, n = cut + (len(m["cut_seeds"]) if "cut_seeds" in m else round((m["successes_cut"] or 0) * k)), n + k
        out.setdefault(env_type, {})["gate"] = [cut, n]
    if results.get("provenance", {}).get("common_noise", True):  # without it the first attempts are not the base's
        for key, per_method in results.get("episodes", {}).items():
            if per_method.get("bgr") and per_method.get("base"):
                env_type, variant = key.split("/", 1)
                n = sum(bool(e["success"]) for eps in per_method["base"] for e in eps)
                out.setdefault(env_type, {})[variant] = [len(cut_successes(per_method["bgr"], per_method["base"])), n]
    for sources in out.values():
        sources["pooled"] = [sum(v[0] for v in sources.values()), sum(v[1] for v in sources.values())]
    return out


def false_trigger_lines(results: dict) -> list[str]:
    """:func:`realised_false_triggers` in sentences, each rate with its 95 % Wilson interval."""
    lines = []
    for env_type, sources in realised_false_triggers(results).items():
        cells = []
        for name, (k, n) in sources.items():
            lo, hi = wilson(k, n)
            cells.append(f"{name} {k}/{n}" + (f" = {k / n:.2f} [{lo:.2f}, {hi:.2f}]" if n else ""))
        lines += ["", f"{env_type}, the monitor on rollouts the base solved (realised false-trigger rate at the "
                  "shipped ratio; gate: its held-out train successes replayed; a variant: `bgr` triggered before "
                  "the base's success step): " + ", ".join(cells)]  # fmt: skip
    return lines


def below_gate(results: dict, key: str) -> str:
    """The label every number of ``key`` (``env_type/variant``) carries when its base failed the gate."""
    return results.get("gate_label", {}).get(key.split("/", 1)[0], "")


def gate_line(m: dict) -> str:
    """One gate record (:func:`lerobot_bgr_tools.base_gate.gate_metrics`) in a sentence."""

    def f(x, fmt="{:.2f}"):
        return "–" if x is None else fmt.format(x)

    verdict = "passed" if m["passed"] else "FAILED (" + "; ".join(m["failed"]) + ")"
    return (
        f"{verdict}; train success {f(m['success'])} of {m['train_episodes']}, single-attempt "
        f"{f(m['single_attempt_success'])}, steps to success {f(m['mean_steps_to_success'], '{:.0f}')} "
        f"(demos {m['expert_mean_length']:.0f}), successes cut {f(m['successes_cut'])} at ratio "
        f"{m['progress_ratio']:.3f}; failing flagged rollouts caught within {m['thresholds']['within']} steps "
        f"{f(m['failures_caught'])} of {m['failing_flagged']} (mean delay {f(m['mean_detection_delay'], '{:.1f}')})"
    )


def gate_table(results: dict) -> str:
    """The gate and calibration lines of :func:`markdown_table`, for a run that stopped after the gate."""
    lines = []
    for env_type, per_model in results.get("gate", {}).items():
        lines.append(f"{env_type}: base-quality gate on held-out start states (lerobot_bgr_tools.base_gate):")
        for seed, g in per_model.items():
            for variant, m in g["variants"].items():
                lines.append(f"- model {seed}, {variant}: " + gate_line(m))
        lines.append("")
    return "\n".join(lines)


def write_gate(results: dict, out: Path) -> None:
    """results.json and results.md of a run that stopped after the gate (no BGR numbers, no figures)."""
    (out / "results.json").write_text(json.dumps(results, indent=1))
    (out / "results.md").write_text(gate_table(results))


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
    ax.set_xticks(range(len(keys)), [k + ("\n(base below the gate)" if below_gate(results, k) else "") for k in keys])
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success rate")
    ax.set_title(f"preset {results['preset']}: matched start states, mean ± std over model seeds")
    ax.legend(fontsize=8, ncol=4, loc="upper center", bbox_to_anchor=(0.5, -0.12))
    fig.tight_layout()
    fig.savefig(out / "success.png", dpi=110)
    plt.close(fig)

    for key, recs in traces.items():
        records = [StepRecord.from_dict(r) for r in recs]
        envs = sorted({r.env_index for r in records if r.triggered}) or [0]
        env = envs[0]
        fig, ax = plt.subplots(figsize=(7, 3.4))
        plot_trace(ax, [r for r in records if r.env_index == env], f"{key}, bgr, env {env}: progress test")
        fig.tight_layout()
        fig.savefig(out / f"trace_{key.replace('/', '_')}.png", dpi=110)
        plt.close(fig)

    for key in keys:
        if key.startswith("bgr_caddy/"):
            plot_grasp_points(results["episodes"][key], key, out / f"grasp_points_{key.replace('/', '_')}.png")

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


def plot_grasp_points(episodes: dict, key: str, path: Path, max_episodes: int = 16) -> None:
    """The paper's Fig. exp2: consecutive attempts on the caddy without and with skew, in the caddy's frame.

    Each trigger's end-effector position is where an attempt got stuck; lines join an episode's attempts in
    order, a star marks where the successful grasp was. Blocked affordances are drawn hatched.
    """
    from matplotlib.patches import Rectangle

    from lerobot_bgr_envs.caddy_geometry import AFFORDANCES, DEFAULT_BLOCKED, TAB, TRAY

    fig, axes = plt.subplots(1, 2, figsize=(9, 4.6), sharex=True, sharey=True)
    cmap = plt.get_cmap("viridis")
    for ax, method in zip(axes, ("bgr_no_skew", "bgr"), strict=True):
        ax.add_patch(Rectangle((-TRAY[0], -TRAY[1]), 2 * TRAY[0], 2 * TRAY[1], fill=False, color="0.4"))
        for s in (-1, 1):
            ax.add_patch(Rectangle((-TAB[0], s * TRAY[1] - (s < 0) * 2 * TAB[1]), 2 * TAB[0], 2 * TAB[1],
                                   fill=False, color="0.4"))  # fmt: skip
        for a in AFFORDANCES:
            blocked = a.name in DEFAULT_BLOCKED and key.endswith("/test")
            ax.plot(a.point[0], a.point[1], "s", ms=9, mfc="none", mec="red" if blocked else "green")
            ax.annotate(a.name + (" (blocked)" if blocked else ""), a.point[:2], fontsize=6, xytext=(4, 4),
                        textcoords="offset points")  # fmt: skip
        for ep in (episodes[method][0] if episodes.get(method) else [])[:max_episodes]:
            if not ep.get("start_env_state"):
                continue
            pts_line = caddy_frame_points(ep)
            pts = pts_line[:-1] if ep.get("success_point") else pts_line
            if ep.get("success_point"):
                ax.plot(*pts_line[-1], "*", ms=11, color="gold", mec="k", mew=0.5)
            if len(pts_line) > 1:
                ax.plot(*np.array(pts_line).T, color="0.6", lw=0.7, zorder=1)
            for i, p in enumerate(pts):
                ax.plot(p[0], p[1], "o", ms=5, color=cmap(min(i, 4) / 4), zorder=2)
        gap, n = mean_attempt_gap(episodes.get(method, []))
        gap_text = f"\nmean gap between consecutive attempts {gap * 100:.1f} cm ({n})" if gap is not None else ""
        ax.set_title(f"{method}: attempts (o: 1st dark → later light), ★ success{gap_text}", fontsize=9)
        ax.set_aspect("equal")
        ax.set_xlabel("caddy x (m)")
    axes[0].set_ylabel("caddy y (m)")
    fig.suptitle(f"{key}: where consecutive attempts went (first model seed)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
