"""The BGR value head: progress as a categorical distribution, trained on expert demos."""

import statistics
from collections import defaultdict

import numpy as np
import torch
import torchvision
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_STATE
from torch import Tensor, nn

from lerobot_bgr.progress import bin_centers, progress_to_bin, soft_bin_targets
from lerobot_policy_bgr.bgr_value.configuration_bgr_value import BGRValueConfig
from lerobot_policy_bgr.checkpoint_safety import UnsafeCheckpointError, check_checkpoint, local_checkpoint


def _groupnorm_instead_of_batchnorm(module: nn.Module) -> None:
    """BatchNorm statistics are unreliable with small CPU batches; GroupNorm has none."""
    for name, child in module.named_children():
        if isinstance(child, nn.BatchNorm2d):
            setattr(module, name, nn.GroupNorm(max(1, child.num_features // 16), child.num_features))
        else:
            _groupnorm_instead_of_batchnorm(child)


class CameraEncoder(nn.Module):
    """One ResNet per camera (as in the paper), average-pooled and projected."""

    def __init__(self, config: BGRValueConfig) -> None:
        super().__init__()
        net = getattr(torchvision.models, config.vision_backbone)(weights=config.pretrained_backbone_weights)
        if not hasattr(net, "fc"):
            raise ValueError(f"vision_backbone {config.vision_backbone!r} is not a torchvision ResNet")
        in_dim = net.fc.in_features
        self.backbone = nn.Sequential(*list(net.children())[:-2])  # drop avgpool and fc
        if config.use_group_norm:
            _groupnorm_instead_of_batchnorm(self.backbone)
        self.resize = torchvision.transforms.Resize(config.resize_shape) if config.resize_shape else None
        self.pool = nn.AdaptiveAvgPool2d(1)
        self.proj = nn.Sequential(nn.Linear(in_dim, config.image_feature_dim), nn.ReLU())

    def forward(self, x: Tensor) -> Tensor:
        if self.resize is not None:
            x = self.resize(x)
        return self.proj(self.pool(self.backbone(x)).flatten(1))


def non_finite_message(batch: dict, per_item: Tensor) -> str:
    """Why training stops at a non-finite loss: the first such item's episode and frame, and the inputs that are
    not finite there (NaN data trains silently into a checkpoint of NaN weights otherwise)."""
    i = int((~torch.isfinite(per_item)).nonzero()[0, 0])

    def at(key):
        v = batch.get(key)
        return int(v.flatten()[i]) if isinstance(v, Tensor) and v.numel() > i else "?"

    bad = sorted(
        k for k, v in batch.items()
        if isinstance(v, Tensor) and v.is_floating_point() and v.shape[:1] == per_item.shape[:1]
        and not torch.isfinite(v[i]).all()
    )  # fmt: skip
    where = f"episode {at('episode_index')}, frame {at('frame_index')} (dataset index {at('index')})"
    what = f"non-finite values in {', '.join(bad)}" if bad else "the inputs are finite: the head itself diverged"
    return f"bgr_value: non-finite loss at {where}: {what}; fix the data (or lower the learning rate) and retrain"


def episode_tables(dataset_meta, only: dict[int, bool] | None = None) -> tuple[Tensor, Tensor, dict[str, list[int]]]:
    """(first global index, length) per episode index, and the episode lengths of each task (of the episodes
    ``only`` maps to True, where given)."""
    eps = dataset_meta.episodes
    ep_idx = [int(i) for i in eps["episode_index"]]
    size = max(ep_idx) + 1
    start = torch.full((size,), -1, dtype=torch.long)
    length = torch.zeros(size, dtype=torch.long)
    start[ep_idx] = torch.as_tensor([int(v) for v in eps["dataset_from_index"]])
    length[ep_idx] = torch.as_tensor([int(v) for v in eps["length"]])
    by_task: dict[str, list[int]] = defaultdict(list)
    tasks = eps["tasks"] if "tasks" in eps.column_names else [[] for _ in ep_idx]
    for e, n, ts in zip(ep_idx, length[ep_idx].tolist(), tasks, strict=True):
        if only is not None and not only[e]:
            continue
        for t in ts or []:
            by_task[t].append(n)
    return start, length, dict(by_task)


def episode_start_states(dataset_meta, key: str = OBS_STATE) -> Tensor | None:
    """``[episodes, D]``: each episode's first ``key`` frame (a state or the action), read from the dataset's
    parquet files (only that column); None where the dataset has no such feature or its data is not on disk."""
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    if key not in (dataset_meta.features or {}):
        return None
    eps = dataset_meta.episodes
    firsts = [int(i) for i in eps["dataset_from_index"]]
    files = sorted({str(dataset_meta.get_data_file_path(int(e))) for e in eps["episode_index"]})
    rows: dict[int, list[float]] = {}
    for f in files:
        path = dataset_meta.root / f
        if not path.is_file():
            return None
        table = pq.read_table(path, columns=["index", key])
        table = table.filter(pc.is_in(table["index"], value_set=pa.array(firsts, type=pa.int64())))
        for i, v in zip(table["index"].to_pylist(), table[key].to_pylist(), strict=True):
            rows[int(i)] = v
    if len(rows) != len(firsts):
        return None
    return torch.tensor([rows[i] for i in firsts], dtype=torch.float32)


def episode_successes(dataset_meta, key: str) -> dict[int, bool]:
    """Which episodes succeeded: episode index -> whether some frame's ``key`` (e.g. ``next.reward``) is > 0, read
    from the dataset's parquet files (only those two columns)."""
    import pyarrow.parquet as pq

    if key not in (dataset_meta.features or {}):
        raise ValueError(
            f"learn_from_failures needs the per-frame column {key!r} (which episodes succeeded), but the dataset "
            f"has {sorted(dataset_meta.features or {})}. Record rollouts with `lerobot-bgr record-rollouts "
            f"--merge-with <demos>`, or name the column with --policy.success_key"
        )
    eps = dataset_meta.episodes
    files = sorted({str(dataset_meta.get_data_file_path(int(e))) for e in eps["episode_index"]})
    out: dict[int, bool] = {}
    for f in files:
        path = dataset_meta.root / f
        if not path.is_file():
            raise FileNotFoundError(f"learn_from_failures reads {key!r} from the dataset's data, but {path} is missing")
        table = pq.read_table(path, columns=["episode_index", key])
        values = np.asarray(table[key].to_pylist(), dtype=np.float64).reshape(table.num_rows, -1).max(-1)
        for e, v in zip(table["episode_index"].to_pylist(), values, strict=True):
            out[int(e)] = out.get(int(e), False) or bool(v > 0)
    missing = sorted({int(e) for e in eps["episode_index"]} - set(out))
    if missing:
        raise ValueError(f"episodes {missing[:10]} have no {key!r} rows in the dataset's data files")
    return out


class BGRValuePolicy(PreTrainedPolicy):
    """Value head ``V_phi`` of Bellman-Guided Retrials (BGR).

    Paper: "To Err is Robotic: Rapid Value-Based Trial-and-Error during Deployment" (Sections 3.2, 5;
    appendix "Value Function"). It predicts task progress ``t / (T - 1)`` of a demo frame as a distribution
    over ``num_bins`` bins (bin convention in :mod:`lerobot_bgr.progress`). Targets come from the dataset's own
    episode metadata (``index`` minus the episode's first index, over its length), so no extra column is
    needed. It is not an action policy: ``select_action`` raises; the ``bgr`` policy queries
    :meth:`predict_value_distribution`.
    """

    config_class = BGRValueConfig
    name = "bgr_value"

    def __init__(self, config: BGRValueConfig, dataset_stats=None, dataset_meta=None, **kwargs) -> None:
        super().__init__(config)
        config.validate_features()
        self.config = config
        self.encoders = nn.ModuleDict({k.replace(".", "_"): CameraEncoder(config) for k in config.value_image_keys})
        feats = config.input_features
        state_dim = sum(int(feats[k].shape[0]) for k in config.value_state_keys)
        dims = [len(self.encoders) * config.image_feature_dim + state_dim, *config.hidden_dims]
        layers: list[nn.Module] = []
        for a, b in zip(dims[:-1], dims[1:], strict=True):
            layers += [nn.Linear(a, b), nn.ReLU(), nn.Dropout(config.dropout)]
        self.head = nn.Sequential(*layers, nn.Linear(dims[-1], config.num_bins))
        # Episode tables for progress targets: training-time only, rebuilt from the dataset, never saved.
        self.register_buffer("_episode_start", torch.zeros(0, dtype=torch.long), persistent=False)
        self.register_buffer("_episode_length", torch.zeros(0, dtype=torch.long), persistent=False)
        self.register_buffer("_episode_success", torch.zeros(0, dtype=torch.bool), persistent=False)
        self.failure_horizon: int | None = None  # the resolved config.failure_horizon, with learn_from_failures
        if dataset_meta is not None:
            self.set_dataset_meta(dataset_meta)

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, *, config=None, **kwargs) -> "BGRValuePolicy":
        """LeRobot's loader, after :func:`~lerobot_policy_bgr.checkpoint_safety.check_checkpoint` (a hub id is
        fetched as JSON and safetensors files first)."""
        path = local_checkpoint(str(pretrained_name_or_path), kwargs.pop("revision", None))
        check_checkpoint(path, "bgr_value")
        kwargs.setdefault("strict", True)  # a missing tensor is an error, not a randomly initialised layer
        try:
            return super().from_pretrained(path, config=config, **kwargs)
        except RuntimeError as e:
            if "state_dict" not in str(e) and "size mismatch" not in str(e) and "Missing" not in str(e):
                raise
            raise UnsafeCheckpointError(
                f"bgr_value weights {path}/model.safetensors do not match the head its config builds: {e}"
            ) from None

    def set_dataset_meta(self, dataset_meta) -> None:
        """Read episode boundaries (for targets) and record demo-length statistics in the config."""
        order = [int(e) for e in dataset_meta.episodes["episode_index"]]  # the episodes' order in the metadata
        won = episode_successes(dataset_meta, self.config.success_key) if self.config.learn_from_failures else None
        start, length, by_task = episode_tables(dataset_meta, only=won)
        success = torch.zeros_like(start, dtype=torch.bool)
        if won is not None:
            success[order] = torch.tensor([won[e] for e in order])
            if success[order].all():
                raise ValueError(
                    f"learn_from_failures: every episode of the dataset succeeded ({self.config.success_key!r} > 0 "
                    "in each), so there is no failure to learn from; add failed rollouts (`lerobot-bgr "
                    "record-rollouts --merge-with <demos>`) or set --policy.learn_from_failures=false"
                )
        else:
            success[order] = True  # the paper: every episode is an expert demo
        self._episode_start = start.to(self._episode_start.device)
        self._episode_length = length.to(self._episode_length.device)
        self._episode_success = success.to(self._episode_start.device)
        lengths = length[(start >= 0) & success].tolist()
        if not lengths:
            raise ValueError("the dataset has no successful episodes to learn progress from")
        # on the monitor's scale (rate 1 / mean length) success more than a mean episode away is progress <= 0
        self.failure_horizon = self.config.failure_horizon or round(statistics.fmean(lengths))
        self.config.episode_length_mean = float(statistics.fmean(lengths))
        self.config.episode_length_median = float(statistics.median(lengths))
        self.config.episode_length_by_task = {t: float(statistics.fmean(v)) for t, v in sorted(by_task.items())}
        keep = success[order]  # start means over successful episodes (the rows follow the metadata's order)
        for key, field_name in ((OBS_STATE, "start_state_mean"), (ACTION, "start_action_mean")):
            starts = episode_start_states(dataset_meta, key)
            setattr(self.config, field_name, None if starts is None else [float(x) for x in starts[keep].mean(0)])
        names = (dataset_meta.features or {}).get(ACTION, {}).get("names")
        if isinstance(names, dict):  # {"motors": [...]} in some LeRobot datasets
            names = next(iter(names.values()), None)
        self.config.action_names = [str(n) for n in names] if isinstance(names, list) else None

    @property
    def episode_succeeded(self) -> Tensor:
        """``[episodes]`` bool: which of the training dataset's episodes count as successes (all, unless
        ``learn_from_failures`` read them off ``success_key``)."""
        return self._episode_success[self._episode_start >= 0].clone()

    # ----------------------------------------------------------------------------------------------- inputs
    def _check_keys(self, batch: dict[str, Tensor]) -> None:
        needed = self.config.value_image_keys + self.config.value_state_keys
        missing = [k for k in needed if k not in batch]
        if missing:
            present = sorted(k for k in batch if k.startswith("observation."))
            raise ValueError(f"bgr_value is missing input keys {missing}; the batch has {present}")

    def _logits(self, batch: dict[str, Tensor]) -> Tensor:
        self._check_keys(batch)
        parts = []
        for key in self.config.value_image_keys:
            img = batch[key]
            if img.ndim != 4:
                raise ValueError(f"{key} must be a (B, C, H, W) batch, got shape {tuple(img.shape)}")
            expected = tuple(self.config.image_features[key].shape)
            if tuple(img.shape[1:]) != expected:
                raise ValueError(f"{key} has shape {tuple(img.shape[1:])} per item, the head was built for {expected}")
            parts.append(self.encoders[key.replace(".", "_")](img))
        for key in self.config.value_state_keys:
            x = batch[key]
            if x.ndim != 2:
                raise ValueError(f"{key} must be a (B, D) batch, got shape {tuple(x.shape)}")
            parts.append(x)
        return self.head(torch.cat(parts, dim=-1))

    def predict_value_distribution(self, batch: dict[str, Tensor]) -> Tensor:
        """``[B, num_bins]`` progress probabilities for a preprocessed (normalised) batch."""
        return torch.softmax(self._logits(batch), dim=-1)

    def expected_progress(self, batch: dict[str, Tensor]) -> Tensor:
        """``[B]`` mean progress under :meth:`predict_value_distribution` (bin centres)."""
        p = self.predict_value_distribution(batch)
        return p @ bin_centers(self.config.num_bins, p.dtype, p.device)

    # -------------------------------------------------------------------------------------------- training
    def progress_targets(self, batch: dict[str, Tensor]) -> Tensor:
        """Progress ``t / (T - 1)`` of each frame in its episode (``1`` at the final, success, frame)."""
        if "index" not in batch or "episode_index" not in batch:
            raise ValueError(
                "bgr_value training needs the dataset's 'index' and 'episode_index' in the batch "
                f"(LeRobotDataset provides them); got keys {sorted(batch)}"
            )
        if self._episode_length.numel() == 0:
            raise ValueError("bgr_value was built without dataset metadata, so it cannot compute progress targets")
        idx = batch["index"].long().flatten().to(self._episode_start.device)
        ep = batch["episode_index"].long().flatten().to(self._episode_start.device)
        if (ep < 0).any() or (ep >= self._episode_start.numel()).any() or (self._episode_start[ep] < 0).any():
            raise ValueError(f"episode indices {ep.unique().tolist()} are not in the dataset metadata")
        t = idx - self._episode_start[ep]
        length = self._episode_length[ep]
        if (t < 0).any() or (t >= length).any():
            raise ValueError("frame indices fall outside their episodes: dataset metadata and batch disagree")
        return t.float() / (length - 1).clamp_min(1).float()

    def progress_labels(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        """``(progress, weight)`` per frame: :meth:`progress_targets` with weight 1 in successful episodes; in a
        failed one (``learn_from_failures``), progress 0 with weight 1 where at least ``failure_horizon`` steps
        without success follow the frame, weight 0 (left out) nearer the end."""
        progress = self.progress_targets(batch)
        idx = batch["index"].long().flatten().to(self._episode_start.device)
        ep = batch["episode_index"].long().flatten().to(self._episode_start.device)
        won = self._episode_success[ep]
        steps_left = self._episode_length[ep] - (idx - self._episode_start[ep])  # actions from this frame on
        weight = torch.where(won | (steps_left >= (self.failure_horizon or 0)), 1.0, 0.0)
        return torch.where(won, progress, torch.zeros_like(progress)), weight

    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        logits = self._logits(batch)
        progress, weight = (x.to(logits.device) for x in self.progress_labels(batch))
        num_bins = self.config.num_bins
        if self.config.soft_targets:
            target = soft_bin_targets(progress, num_bins).to(logits.dtype)
        else:
            target = nn.functional.one_hot(progress_to_bin(progress, num_bins), num_bins).to(logits.dtype)
        logp = torch.log_softmax(logits, dim=-1)
        per_item = -(target * logp).sum(-1) * weight
        if not torch.isfinite(per_item).all():
            raise FloatingPointError(non_finite_message(batch, per_item))
        with torch.no_grad():
            p = logp.exp()
            mean = p @ bin_centers(num_bins, p.dtype, p.device)
            used = weight.sum().clamp_min(1)
            info = {
                "mae_progress": ((mean - progress).abs() * weight).sum().item() / used.item(),
                "bin_acc": ((p.argmax(-1) == progress_to_bin(progress, num_bins)) * weight).sum().item() / used.item(),
            }
            if self.config.learn_from_failures:
                info["failure_frames"] = (
                    (weight * ~self._episode_success[batch["episode_index"].long().flatten()]).mean().item()
                )
        if reduction == "none":
            return per_item, info
        return per_item.sum() / used, info

    # ---------------------------------------------------------------------------------- policy interface
    def get_optim_params(self) -> dict:
        return self.parameters()

    def reset(self) -> None:
        """Stateless: nothing to reset between episodes."""

    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        raise NotImplementedError(
            "bgr_value is a value head, not an action policy: use it as --policy.value_policy_path of a "
            "'bgr' policy, or call predict_value_distribution()"
        )

    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        return self.predict_action_chunk(batch)
