"""``lerobot-bgr teleop``: record your own Franka demos with a robosuite input device (keyboard, SpaceMouse).

Any ``robosuite.devices.Device`` works: each control step its ``get_controller_state()`` gives a position
delta ``dpos``, a rotation delta ``raw_drotation`` (axis-angle, tool frame), ``grasp`` and ``reset``. The
recorder integrates them into the env's absolute targets, so teleoperated and scripted demos share one
action space and one LeRobotDataset v3 format. A ``reset`` from the device throws the attempt away; an
attempt that does not succeed within ``--max-steps`` is rejected (expert-only data, as the paper's).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from lerobot_bgr_envs.tasks import TASKS

if TYPE_CHECKING:
    from lerobot.datasets import LeRobotDataset

ENVS = {k: t.make_env for k, t in TASKS.items() if t.teleop}


class DeviceTeleop:
    """Turns device deltas into absolute ``[pos, r, gripper]`` targets for a :class:`FrankaGymEnv`."""

    def __init__(self, device, pos_scale: float = 1.0, rot_scale: float = 1.0) -> None:
        self.device, self.pos_scale, self.rot_scale = device, pos_scale, rot_scale

    def start(self, agent_pos: np.ndarray) -> None:
        self.pos = np.asarray(agent_pos[:3], dtype=np.float64).copy()
        self.rot = Rotation.from_rotvec(agent_pos[3:6])
        if hasattr(self.device, "start_control"):
            self.device.start_control()

    def act(self) -> np.ndarray | None:
        """The next absolute action, or None when the operator asked for a reset."""
        state = self.device.get_controller_state()
        if state.get("reset"):
            return None
        dpos, drot = np.asarray(state["dpos"], float), np.asarray(state["raw_drotation"], float)
        if dpos.shape != (3,) or drot.shape != (3,) or not (np.isfinite(dpos).all() and np.isfinite(drot).all()):
            raise ValueError(f"device gave dpos {dpos!r} / raw_drotation {drot!r}; expected 3 finite numbers each")
        self.pos = self.pos + dpos * self.pos_scale
        self.rot = self.rot * Rotation.from_rotvec(drot * self.rot_scale)
        gripper = 1.0 if state["grasp"] else -1.0
        return np.concatenate([self.pos, self.rot.as_rotvec(), [gripper]]).astype(np.float32)


def record_teleop(
    env,
    teleop: DeviceTeleop,
    root: Path,
    repo_id: str,
    episodes: int,
    *,
    seed: int = 0,
    max_steps: int = 600,
    max_attempts: int | None = None,
    use_videos: bool = True,
    progress: bool = True,
) -> tuple[LeRobotDataset, dict]:
    """Record ``episodes`` successful teleoperated demos (attempt ``i`` uses seed ``seed + i``)."""
    from lerobot.datasets import LeRobotDataset  # here, not at import: `lerobot-bgr teleop --help` stays light
    from lerobot.utils.constants import ACTION

    from lerobot_bgr_envs.recording import dataset_features, obs_to_frame

    features = dataset_features(env.observation_space, env.action_space.shape[0], use_videos)
    ds = LeRobotDataset.create(repo_id, fps=20, features=features, root=root, use_videos=use_videos)
    kept, rejected = [], []
    bar = tqdm(total=episodes, desc="teleop demos", disable=not progress)
    attempt = 0
    while len(kept) < episodes and (max_attempts is None or attempt < max_attempts):
        obs, _ = env.reset(seed=seed + attempt)
        teleop.start(obs["agent_pos"])
        frames, success = [], False
        for _ in range(max_steps):
            action = teleop.act()
            if action is None:
                break
            frames.append(obs_to_frame(obs) | {ACTION: action, "task": env.task_description})
            obs, _, terminated, _, info = env.step(action)
            if info["is_success"]:
                success = True
                break
        if success:
            for f in frames:
                ds.add_frame(f)
            ds.save_episode()
            kept.append(seed + attempt)
            bar.update(1)
        else:
            rejected.append(seed + attempt)
        attempt += 1
    bar.close()
    ds.finalize()
    return ds, {"kept": kept, "rejected": rejected}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--env", required=True, choices=sorted(ENVS), help="which Franka task")
    parser.add_argument("--task", default="train", help="task variant (demos come from train variants)")
    parser.add_argument(
        "--device",
        default="keyboard",
        choices=("keyboard", "spacemouse"),
        help="robosuite's input device: keyboard (needs a display for pynput) or a 3Dconnexion SpaceMouse (hidapi)",
    )
    parser.add_argument("--episodes", type=int, required=True, help="successful demos to keep")
    parser.add_argument("--root", type=Path, required=True, help="output dataset directory")
    parser.add_argument("--repo-id", required=True, help="dataset repo id (any name when not pushing)")
    parser.add_argument("--obs-type", default="pixels_state", help="state / pixels / pixels_state")
    parser.add_argument("--image-size", type=int, default=84, help="side of the square camera images")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first attempt (attempt i: seed + i)")
    parser.add_argument(
        "--pos-scale", type=float, default=1.0, help="scales the device's position input (finer or faster moves)"
    )
    parser.add_argument("--push-to-hub", action="store_true", help="push the finished dataset to the hub")


def _device(name: str, rs_env) -> object:
    # imported here: the keyboard needs pynput and a display, the SpaceMouse hidapi and the hardware
    if name == "keyboard":
        from robosuite.devices import Keyboard

        return Keyboard(env=rs_env)
    from robosuite.devices import SpaceMouse

    return SpaceMouse(env=rs_env)


def run(args: argparse.Namespace, device_factory: Callable | None = None) -> dict:
    from lerobot_bgr_envs.entry_points import load_object

    env = load_object(ENVS[args.env])(args.task, args.obs_type, args.image_size)
    device = (device_factory or _device)(args.device, env._rs)
    ds, result = record_teleop(
        env, DeviceTeleop(device, pos_scale=args.pos_scale), args.root, args.repo_id, args.episodes, seed=args.seed
    )
    print(f"kept {len(result['kept'])} demos in {args.root}, rejected {len(result['rejected'])} attempts")
    if args.push_to_hub:
        ds.push_to_hub()
    env.close()
    return result
