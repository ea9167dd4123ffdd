"""Figures people would rather look at than read (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from lerobot_bgr.telemetry import StepRecord  # noqa: E402


def plot_trace(ax, records: list[StepRecord], title: str = "") -> None:
    """Delta upper bound vs threshold over an episode, with triggers and recovery spans (paper Fig. exp1)."""
    steps = [r.step for r in records]
    ax.plot(steps, [r.delta_upper_bound for r in records], label="upper bound of V(s_t) - V(s_{t-k})")
    ax.plot(steps, [r.threshold for r in records], "--", color="green", label="expected progress over k")
    ax.plot(steps, [r.value_mean for r in records], color="gray", alpha=0.6, label="expected progress V(s_t)")
    for r in records:
        if r.recovering:
            ax.axvspan(r.step - 0.5, r.step + 0.5, color="tab:blue", alpha=0.08, lw=0)
        if r.triggered:
            ax.axvline(r.step, color="red", lw=1)
    ax.set_xlabel("step")
    ax.set_ylabel("progress")
    ax.set_title(title)
    ax.legend(loc="lower right", fontsize=7)


def plot_demo(world, results: dict, summary: dict, example, path: Path) -> Path:
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.3))
    modes = list(summary)
    axes[0].bar(
        modes,
        [summary[m]["success"] for m in modes],
        yerr=[summary[m]["success_stderr"] for m in modes],
        color=["gray", "tab:orange", "tab:cyan", "tab:blue"],
    )
    axes[0].set_ylim(0, 1)
    axes[0].set_ylabel("success rate")
    axes[0].set_title(f"matched seeds, n={summary[modes[0]]['n_episodes']} per method")

    plot_trace(axes[1], example.records, "bgr: progress test over one episode (red: trigger)")

    goals, free = world.goals, ~example.blocked
    ax = axes[2]
    ax.scatter(goals[free, 0], goals[free, 1], marker="*", s=220, color="gold", edgecolor="k", label="free goal")
    ax.scatter(
        goals[~free, 0],
        goals[~free, 1],
        marker="*",
        s=220,
        color="lightgray",
        edgecolor="k",
        label="blocked goal (hidden)",
    )
    for g in goals[~free]:
        w = g / g.norm() * world.wall_radius
        ax.plot(
            [w[0] - 0.12 * g[1], w[0] + 0.12 * g[1]],
            [w[1] + 0.12 * g[0], w[1] - 0.12 * g[0]],
            color="k",
            lw=3,
            alpha=0.3,
        )
    p = example.path
    ax.plot(p[:, 0], p[:, 1], color="tab:blue", lw=1, label="bgr path")
    if len(example.avoid):
        ax.scatter(example.avoid[:, 0], example.avoid[:, 1], marker="x", color="red", s=80, label="avoidance set")
    ax.set_xlim(-1, 1)
    ax.set_ylim(-1, 1.3)
    ax.set_aspect("equal")
    ax.set_title("skewed retries leave remembered failures")
    ax.legend(fontsize=7, loc="upper center", ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
