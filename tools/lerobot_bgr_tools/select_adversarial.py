"""``lerobot-bgr select-adversarial``: the paper's adversarial SimObjectLift objects for a trained base policy.

The paper's appendix: "we run a search over a set of novel objects and pick the objects that yielded the lowest
success rates on the base policy". Every object of the candidate pool (novel: neither train nor test draws) is
tried ``--episodes`` times by the bare base policy on matched start states; the ``--n`` with the lowest success
rate are written to ``--out`` with every object's rate, and can be evaluated with
``--env.type=bgr_objectlift --env.task=adversarial --env.objects='[...]'`` (or the benchmark's
``--adversarial-objects``). The built-in ``adversarial`` split is chosen by construction instead (objects.py), so
that a split exists before any policy does.

Whether a retry *can* succeed on an object: the scripted expert, which grasps at a random point each try, is run
``--expert-episodes`` times on each object (the same start states), and its success rate is written beside the
base's. An object nobody lifts measures nothing about retries; ``--min-expert-success`` (default 0: the paper's
rule, every object eligible) keeps such objects out of the pick.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
from pathlib import Path

from tqdm import tqdm


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--base", required=True, help="a trained base policy checkpoint (pretrained_model dir)")
    parser.add_argument("--out", type=Path, required=True, help="where the selection (JSON) is written")
    parser.add_argument("--pool", type=int, default=50, help="candidate objects to try (candidate_pool's first)")
    parser.add_argument("--n", type=int, default=10, help="how many objects to keep")
    parser.add_argument("--episodes", type=int, default=4, help="tries per object (matched start states)")
    parser.add_argument("--horizon", type=int, default=400, help="policy steps per try (the paper's 400)")
    parser.add_argument("--eval-seed", type=int, default=200_000, help="first start-state seed")
    parser.add_argument(
        "--expert-episodes",
        type=int,
        default=4,
        help="tries of the scripted expert per object (a random grasp point each): can a retry succeed there?",
    )
    parser.add_argument(
        "--min-expert-success",
        type=float,
        default=0.0,
        help="pick only objects the expert lifts at least this often (0: the paper's rule, every object eligible)",
    )
    parser.add_argument("--device", default="cpu")


def _load_base(path: str, device: str):
    from lerobot.policies.factory import get_policy_class

    from lerobot_bgr_tools.factory import policy_config
    from lerobot_policy_bgr.bgr.subpolicies import load_sub_policy

    config = policy_config(path)
    config.device = device
    with contextlib.redirect_stdout(io.StringIO()):  # LeRobot prints a line per weights file
        return load_sub_policy(path, config, get_policy_class(config.type), "base", device)


def run(args: argparse.Namespace) -> dict:
    """``lerobot-bgr`` subcommand: the parsed flags passed to :func:`select_adversarial_objects`."""
    return select_adversarial_objects(
        args.base,
        args.out,
        pool_size=args.pool,
        n=args.n,
        episodes=args.episodes,
        horizon=args.horizon,
        eval_seed=args.eval_seed,
        expert_episodes=args.expert_episodes,
        min_expert_success=args.min_expert_success,
        device=args.device,
    )


HOLD_STEPS = 20  # an expert try that has held at its lift height this long without success has failed


def expert_success(object_id: str, seeds: list[int]) -> float:
    """How often the scripted SimObjectLift expert (a random grasp point per try, no retries) lifts the object
    within its demo step limit, over one try per start state in ``seeds``."""
    if not seeds:
        raise ValueError("expert_success needs at least one start state")
    import numpy as np

    from lerobot_bgr_envs.entry_points import load_object
    from lerobot_bgr_envs.objectlift import SimObjectLiftEnv
    from lerobot_bgr_envs.tasks import TASKS

    task = TASKS["bgr_objectlift"]
    make_expert = load_object(task.expert)
    env = SimObjectLiftEnv("adversarial", objects=(object_id,))
    try:
        lifted = 0
        for seed in seeds:
            env.reset(seed=seed)
            expert = make_expert(env, np.random.default_rng(seed))
            for _ in range(task.max_demo_steps):
                _, _, terminated, truncated, info = env.step(expert.act())
                if info["is_success"] or terminated or truncated:
                    break
                if expert.script.phase == "hold" and expert.script.count > HOLD_STEPS:
                    break  # lifted to the top and not holding it: a failed try (saves the rest of the step limit)
            lifted += bool(info["is_success"])
        return lifted / len(seeds)
    finally:
        env.close()


def select_adversarial_objects(
    base_path: str,
    out: Path,
    *,
    pool_size: int = 50,
    n: int = 10,
    episodes: int = 4,
    horizon: int = 400,
    eval_seed: int = 200_000,
    expert_episodes: int = 4,
    min_expert_success: float = 0.0,
    device: str = "cpu",
) -> dict:
    """SimObjectLift's adversarial objects: the ``n`` of ``pool`` candidates the trained ``base`` lifts least
    often over ``episodes`` matched tries each, among those the scripted expert lifts at least
    ``min_expert_success`` of ``expert_episodes`` tries; writes the selection (JSON) to ``out``."""
    import torch

    from lerobot_bgr_envs.objectlift import SimObjectLiftEnv
    from lerobot_bgr_envs.objects import candidate_pool, select_adversarial
    from lerobot_bgr_tools.evaluate import evaluate
    from lerobot_bgr_tools.factory import trained_obs

    if n > pool_size:
        raise ValueError(f"--n {n} is more than the --pool {pool_size} objects it is picked from")
    if not 0.0 <= min_expert_success <= 1.0:
        raise ValueError(f"--min-expert-success is a rate in [0, 1], got {min_expert_success}")
    if min_expert_success > 0 and expert_episodes < 1:
        raise ValueError("--min-expert-success needs --expert-episodes >= 1 (the expert's rate it filters on)")
    torch.set_num_threads(1)
    base = _load_base(base_path, device)
    env_kwargs = trained_obs(base.policy.config)
    pool = candidate_pool(pool_size)
    seeds = list(range(eval_seed, eval_seed + episodes))
    rates: dict[str, float] = {}
    for spec in tqdm(pool, desc="candidate objects"):
        torch.manual_seed(0)
        outcomes = evaluate(
            base.policy,
            base.preprocessor,
            base.postprocessor,
            lambda spec=spec: SimObjectLiftEnv("adversarial", objects=(spec.id,), **env_kwargs),
            seeds,
            horizon=horizon,
            batch_size=len(seeds),
            progress=lambda n: None,  # one bar over objects is enough
        )
        rates[spec.id] = sum(o.success for o in outcomes) / len(outcomes)
    expert_seeds = list(range(eval_seed, eval_seed + expert_episodes))
    expert = {}  # --expert-episodes 0: no expert tries, every object eligible
    if expert_seeds:
        expert = {spec.id: expert_success(spec.id, expert_seeds) for spec in tqdm(pool, desc="expert tries")}
    eligible = [spec for spec in pool if not expert or expert[spec.id] >= min_expert_success]
    if len(eligible) < n:
        raise SystemExit(f"only {len(eligible)} of {pool_size} objects are lifted by the expert at least "
                         f"{min_expert_success:.2f} of the time: fewer than --n {n} (try a larger --pool or a "
                         "lower --min-expert-success)")  # fmt: skip
    picked = select_adversarial(eligible, lambda spec: rates[spec.id], n=n)
    selection = {
        "base": str(base_path),
        "episodes_per_object": episodes,
        "horizon": horizon,
        "seeds": seeds,
        "success": rates,
        # the scripted expert's success per object over expert_episodes tries (a random grasp point each): can a
        # different attempt lift it at all?
        "expert_episodes": expert_episodes,
        "expert_success": expert,
        "min_expert_success": min_expert_success,
        "selected": [spec.id for spec, _ in picked],
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(selection, indent=1))
    for spec, rate in picked:
        print(f"{spec.id:>20}  success {rate:.2f}  expert {expert.get(spec.id, float('nan')):.2f}  "
              f"mu {spec.friction:.2f}  priority {spec.priority}")  # fmt: skip
    ids = ",".join(selection["selected"])
    print(f"wrote {out}; evaluate with --env.type=bgr_objectlift --env.task=adversarial --env.objects='[{ids}]'")
    return selection


def read_selection(path: Path, flag: str = "selection") -> dict:
    """A :func:`select_adversarial_objects` file, checked: ``file``, ``base`` and its ``selected`` object ids
    (each one in the catalogue); an unreadable or malformed file is an error naming ``flag``."""
    from lerobot_bgr_envs.objects import lookup

    try:
        selection = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise SystemExit(f"{flag}: cannot read {path}: {e}") from None
    ids = selection.get("selected") if isinstance(selection, dict) else None
    if not ids or not isinstance(ids, list) or not all(isinstance(i, str) for i in ids):
        raise SystemExit(f"{flag}: {path} has no 'selected' list of object ids "
                         "(write it with lerobot-bgr select-adversarial --out)")  # fmt: skip
    for object_id in ids:
        try:
            lookup(object_id)
        except ValueError as e:
            raise SystemExit(f"{flag}: {path}: {e}") from None
    return {"file": str(path), "base": selection.get("base"), "selected": ids}
