"""``lerobot-bgr value-report``: check a trained value head on recorded episodes before touching a robot.

For held-out (successful) demo episodes it plots the predicted progress distribution over time against the
true progress (the paper's value-demo figure), prints calibration numbers, and replays
:class:`~lerobot_bgr.ProgressMonitor` with the deployment defaults: any trigger on a successful demo is a
false trigger.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from tqdm import tqdm

if TYPE_CHECKING:  # torch is imported where a report runs: `lerobot-bgr value-report --help` stays light
    import torch

REQUIRED_FILES = ("config.json", "model.safetensors", "policy_preprocessor.json")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--value-path", type=Path, required=True, help="bgr_value checkpoint (pretrained_model dir)")
    parser.add_argument("--repo-id", required=True, help="dataset repo id (any name with --root)")
    parser.add_argument("--root", type=Path, default=None, help="local dataset root (no hub access needed)")
    parser.add_argument("--episodes", type=int, nargs="+", required=True, help="episode indices to report on")
    parser.add_argument("--out", type=Path, required=True, help="output folder for report.json and the plot")
    parser.add_argument("--k", type=int, default=20, help="monitor look-back (paper: 20)")
    parser.add_argument("--n-std", type=float, default=2.0, help="monitor upper bound width (paper: 2)")
    ratio = parser.add_mutually_exclusive_group()
    ratio.add_argument("--progress-ratio", type=float, default=None,
                       help="the monitor's --policy.progress_ratio (default 1, the paper's)")  # fmt: skip
    ratio.add_argument("--calibration", type=Path, default=None,
                       help="a `lerobot-bgr calibrate` output: replay the monitor at its progress_ratio")  # fmt: skip
    parser.add_argument("--skip-near-done", action="store_true",
                        help="replay as --policy.skip_near_done (no trigger near the top bin)")  # fmt: skip
    parser.add_argument("--plot-episodes", type=int, default=4, help="how many episodes to draw")
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--device", default="cpu")


@dataclass
class EpisodeValues:
    episode_index: int
    true_progress: torch.Tensor  # [T]
    probs: torch.Tensor  # [T, B]
    trigger_steps: list[int]

    @property
    def expected(self) -> torch.Tensor:
        from lerobot_bgr.progress import bin_centers

        return self.probs @ bin_centers(self.probs.shape[-1], self.probs.dtype)


def check_checkpoint(path: Path) -> None:
    if not path.is_dir():
        raise FileNotFoundError(f"value checkpoint {path} is not a directory")
    missing = [f for f in REQUIRED_FILES if not (path / f).is_file()]
    if missing:
        raise FileNotFoundError(f"value checkpoint {path} is missing {missing}")


def load_value_head(path: Path, device: str = "cpu"):
    """The head and its saved preprocessor (its own normalisation stats)."""
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_bgr_tools.factory import policy_config
    from lerobot_policy_bgr.bgr_value.modeling_bgr_value import BGRValuePolicy

    check_checkpoint(path)
    cfg = policy_config(path)
    if cfg.type != "bgr_value":
        raise ValueError(f"{path} holds a {cfg.type!r} policy, not a bgr_value head")
    cfg.device = device
    policy = BGRValuePolicy.from_pretrained(path, config=cfg)
    policy.eval()
    pre, _ = make_pre_post_processors(
        cfg, pretrained_path=str(path), preprocessor_overrides={"device_processor": {"device": device}}
    )
    return policy, pre


def rank_correlation(a: torch.Tensor, b: torch.Tensor) -> float:
    """Spearman's rho (average ranks are not needed: the inputs here are continuous)."""
    ra = a.argsort().argsort().double()
    rb = b.argsort().argsort().double()
    ra, rb = ra - ra.mean(), rb - rb.mean()
    denom = ra.norm() * rb.norm()
    return float((ra @ rb) / denom) if denom > 0 else float("nan")


def predict_episodes(policy, preprocessor, dataset, batch_size: int = 64) -> dict[int, EpisodeValues]:
    """Value distributions of every frame of ``dataset``, grouped per episode in frame order."""
    import torch

    from lerobot_policy_bgr.bgr_value.modeling_bgr_value import episode_tables

    with torch.inference_mode():
        return _predict(policy, preprocessor, dataset, batch_size, episode_tables(dataset.meta))


def _predict(policy, preprocessor, dataset, batch_size, tables) -> dict[int, EpisodeValues]:
    import torch

    start, length, _ = tables
    loader = torch.utils.data.DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=0)
    rows: dict[int, list[tuple[int, torch.Tensor]]] = {}
    for batch in tqdm(loader, desc="value head", leave=False):
        check_finite_frames(batch)
        probs = policy.predict_value_distribution(preprocessor(batch)).cpu()
        for idx, ep, p in zip(batch["index"].tolist(), batch["episode_index"].tolist(), probs, strict=True):
            rows.setdefault(int(ep), []).append((int(idx), p))
    out = {}
    for ep, items in rows.items():
        items.sort(key=lambda r: r[0])
        t = torch.tensor([i for i, _ in items]) - start[ep]
        true = t.float() / max(int(length[ep]) - 1, 1)
        out[ep] = EpisodeValues(ep, true, torch.stack([p for _, p in items]).double(), [])
    return out


def check_finite_frames(batch: dict) -> None:
    """Refuse a dataset batch with a NaN or infinite value, naming the key, episode and frame (the value head
    would turn it into a NaN distribution that fails later without saying where it came from)."""
    import torch

    for key, v in batch.items():
        if isinstance(v, torch.Tensor) and v.is_floating_point() and not torch.isfinite(v).all():
            i = int((~torch.isfinite(v.flatten(1))).any(1).nonzero()[0, 0])
            ep, frame = int(batch["episode_index"][i]), int(batch["frame_index"][i])
            raise ValueError(f"the dataset's {key} is not finite at episode {ep}, frame {frame}: fix or drop it")


def replay_monitor(
    episodes: dict[int, EpisodeValues],
    rate: float,
    k: int,
    n_std: float,
    progress_ratio: float = 1.0,
    skip_near_done: bool = False,
) -> None:
    """Fills each episode's ``trigger_steps`` by running the deployment monitor over its frames."""
    from lerobot_bgr.monitor import ProgressMonitor

    for ev in episodes.values():
        mon = ProgressMonitor(expected_progress_per_step=rate, k=k, n_std=n_std, num_envs=1,
                              progress_ratio=progress_ratio, skip_near_done=skip_near_done)  # fmt: skip
        ev.trigger_steps = [t for t, p in enumerate(ev.probs) if bool(mon.update(p.unsqueeze(0))[0])]


def calibration(episodes: dict[int, EpisodeValues]) -> dict[str, float]:
    import torch

    from lerobot_bgr.progress import bin_centers, progress_to_bin

    probs = torch.cat([e.probs for e in episodes.values()])
    true = torch.cat([e.true_progress for e in episodes.values()]).double()
    bins = progress_to_bin(true.clamp(0, 1), probs.shape[-1])
    expected = probs @ bin_centers(probs.shape[-1], probs.dtype)
    nll = -torch.log(probs.gather(-1, bins.unsqueeze(-1)).squeeze(-1).clamp_min(1e-12))
    return {
        "mae_progress": float((expected - true).abs().mean()),
        "nll_true_bin": float(nll.mean()),
        "rank_correlation": float(
            sum(rank_correlation(e.expected, e.true_progress) for e in episodes.values()) / len(episodes)
        ),
        "mean_std_bins": float(
            (
                probs @ (torch.arange(probs.shape[-1], dtype=probs.dtype) ** 2)
                - (probs @ torch.arange(probs.shape[-1], dtype=probs.dtype)) ** 2
            )
            .clamp_min(0)
            .sqrt()
            .mean()
        ),
    }


def plot_episodes(episodes: list[EpisodeValues], threshold: float, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(episodes)
    fig, axes = plt.subplots(1, n, figsize=(4.2 * n, 3.6), squeeze=False)
    for ax, ev in zip(axes[0], episodes, strict=True):
        T = len(ev.true_progress)
        ax.imshow(ev.probs.T.numpy(), origin="lower", aspect="auto", extent=(0, T, 0, 1), cmap="Blues")
        ax.plot(range(T), ev.true_progress.numpy(), color="black", lw=1.5, label="true progress")
        ax.plot(range(T), ev.expected.numpy(), color="tab:orange", lw=1.2, label="expected V(s_t)")
        for t in ev.trigger_steps:
            ax.axvline(t, color="red", lw=1)
        ax.set_title(f"episode {ev.episode_index}: {len(ev.trigger_steps)} false trigger(s)")
        ax.set_xlabel("frame")
        ax.set_ylabel("progress")
        ax.set_ylim(0, 1)
    axes[0][0].legend(loc="upper left", fontsize=7)
    fig.suptitle(
        f"value head on held-out demos (shade: predicted distribution; red: monitor trigger, "
        f"threshold {threshold:.3f} per k)",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def ratio_from_calibration(path: Path) -> float:
    """The ``progress_ratio`` a ``lerobot-bgr calibrate`` output holds; a refused calibration is named on stdout."""
    try:
        record = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise SystemExit(f"--calibration {path}: cannot read a calibration from it ({e})") from None
    if not isinstance(record, dict) or not isinstance(record.get("progress_ratio"), int | float):
        raise SystemExit(f"--calibration {path}: no progress_ratio in it (is it a `lerobot-bgr calibrate` output?)")
    if record.get("reason"):
        print(f"note: the calibration in {path} was refused ({record['reason']}); replaying its ratio anyway")
    return float(record["progress_ratio"])


def run(args: argparse.Namespace) -> dict:
    """``lerobot-bgr`` subcommand: the parsed flags passed to :func:`value_report`."""
    ratio = ratio_from_calibration(args.calibration) if args.calibration else args.progress_ratio
    return value_report(
        args.value_path,
        args.repo_id,
        args.episodes,
        args.out,
        root=args.root,
        k=args.k,
        n_std=args.n_std,
        progress_ratio=1.0 if ratio is None else ratio,
        skip_near_done=args.skip_near_done,
        plotted=args.plot_episodes,
        batch_size=args.batch_size,
        device=args.device,
    )


def value_report(
    value_path: Path,
    repo_id: str,
    episodes: list[int],
    out: Path,
    *,
    root: Path | None = None,
    k: int = 20,
    n_std: float = 2.0,
    progress_ratio: float = 1.0,
    skip_near_done: bool = False,
    plotted: int = 4,
    batch_size: int = 64,
    device: str = "cpu",
) -> dict:
    """A trained ``value_path`` head against true progress on ``episodes`` of a dataset, with the deployment
    monitor replayed over them (its false triggers; at ``progress_ratio``, e.g. a calibration's, and with
    ``skip_near_done`` as ``--policy.skip_near_done``); writes ``report.json`` and a plot to ``out``."""
    from lerobot.datasets import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.utils.feature_utils import dataset_to_policy_features

    policy, pre = load_value_head(value_path, device)
    # the episodes and features are checked on the metadata first: a missing episode must not send
    # LeRobotDataset looking for it on the hub
    meta = LeRobotDatasetMetadata(repo_id, root=root)
    known = set(int(i) for i in meta.episodes["episode_index"])
    unknown = sorted(set(episodes) - known)
    if unknown:
        raise ValueError(
            f"episodes {unknown} are not in dataset {repo_id} (it has episodes 0..{max(known)}, {len(known)} in all)"
        )
    available = dataset_to_policy_features(meta.features)
    for key in policy.config.value_image_keys + policy.config.value_state_keys:
        want = tuple(policy.config.input_features[key].shape)
        if key not in available:
            raise ValueError(f"the value head reads {key}, which dataset {repo_id} does not have")
        if tuple(available[key].shape) != want:
            raise ValueError(
                f"the value head was trained on {key} of shape {want}; dataset {repo_id} has "
                f"{tuple(available[key].shape)} (a value head of another env?)"
            )
    ds = LeRobotDataset(repo_id, root=root, episodes=episodes)
    episodes = predict_episodes(policy, pre, ds, batch_size)
    rate = policy.config.expected_progress_per_step
    if rate is None:
        raise ValueError(f"{value_path} records no demo length statistics (episode_length_mean); retrain it")
    if not (math.isfinite(progress_ratio) and progress_ratio > 0):
        raise ValueError(f"--progress-ratio must be a finite number > 0, got {progress_ratio}")
    replay_monitor(episodes, rate, k, n_std, progress_ratio, skip_near_done)
    report = {
        "value_path": str(value_path),
        "episodes": sorted(episodes),
        **calibration(episodes),
        "monitor": {
            "k": k,
            "n_std": n_std,
            "expected_progress_per_step": rate,
            "progress_ratio": progress_ratio,
            "skip_near_done": skip_near_done,
        },  # fmt: skip
        "false_trigger_rate": sum(bool(e.trigger_steps) for e in episodes.values()) / len(episodes),
        "false_triggers_per_episode": sum(len(e.trigger_steps) for e in episodes.values()) / len(episodes),
        "trigger_steps": {str(e): ev.trigger_steps for e, ev in sorted(episodes.items())},
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "report.json").write_text(json.dumps(report, indent=2))
    shown = [episodes[e] for e in sorted(episodes)[: max(1, plotted)]]
    plot = plot_episodes(shown, progress_ratio * k * rate, out / "value_report.png")
    print(f"value head {value_path} on {len(episodes)} episode(s) of {repo_id}:")
    for key in ("mae_progress", "nll_true_bin", "rank_correlation", "mean_std_bins"):
        print(f"  {key:>22}: {report[key]:.4f}")
    print(f"  {'false_trigger_rate':>22}: {report['false_trigger_rate']:.3f} (k={k}, n_std={n_std}, "
          f"progress_ratio={progress_ratio:g}{', skip_near_done' if skip_near_done else ''})")  # fmt: skip
    print(f"wrote {out / 'report.json'} and {plot}")
    if math.isnan(report["rank_correlation"]):
        print("  (rank correlation is undefined for constant predictions)")
    return report


__all__ = ["EpisodeValues", "add_arguments", "load_value_head", "predict_episodes", "run", "value_report"]
