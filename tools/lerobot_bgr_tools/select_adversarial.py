"""``lerobot-bgr select-adversarial``: the paper's adversarial SimObjectLift objects for a trained base policy.

The paper's appendix: "we run a search over a set of novel objects and pick the objects that yielded the lowest
success rates on the base policy". Every object of the candidate pool (novel: neither train nor test draws) is
tried ``--episodes`` times by the bare base policy on matched start states; the ``--n`` with the lowest success
rate are written to ``--out`` with every object's rate, and can be evaluated with
``--env.type=bgr_objectlift --env.task=adversarial --env.objects='[...]'``. The built-in ``adversarial`` split is
chosen by construction instead (objects.py), so that a split exists before any policy does.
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
        device=args.device,
    )


def select_adversarial_objects(
    base_path: str,
    out: Path,
    *,
    pool_size: int = 50,
    n: int = 10,
    episodes: int = 4,
    horizon: int = 400,
    eval_seed: int = 200_000,
    device: str = "cpu",
) -> dict:
    """SimObjectLift's adversarial objects: the ``n`` of ``pool`` candidates the trained ``base`` lifts least
    often over ``episodes`` matched tries each; writes the selection (JSON) to ``out``."""
    import torch

    from lerobot_bgr_envs.objectlift import SimObjectLiftEnv
    from lerobot_bgr_envs.objects import candidate_pool, select_adversarial
    from lerobot_bgr_tools.evaluate import evaluate
    from lerobot_bgr_tools.factory import trained_obs

    if n > pool_size:
        raise ValueError(f"--n {n} is more than the --pool {pool_size} objects it is picked from")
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
    picked = select_adversarial(pool, lambda spec: rates[spec.id], n=n)
    selection = {
        "base": str(base_path),
        "episodes_per_object": episodes,
        "horizon": horizon,
        "seeds": seeds,
        "success": rates,
        "selected": [spec.id for spec, _ in picked],
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(selection, indent=1))
    for spec, rate in picked:
        print(f"{spec.id:>20}  success {rate:.2f}  mu {spec.friction:.2f}  priority {spec.priority}")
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
