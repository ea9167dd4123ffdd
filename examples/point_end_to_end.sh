#!/usr/bin/env bash
# collect -> train (diffusion base, bgr_value head) -> value report -> evaluate bgr, all with the stock CLIs,
# on the PointGoals task (no simulator, CPU, a few minutes). Usage: bash examples/point_end_to_end.sh [OUT_DIR]
set -euo pipefail
OUT=${1:-outputs/point_example}
export OMP_NUM_THREADS=1
DATA=$OUT/demos

# 1. 80 scripted-expert demos of the train variant (all goals free), 2 workers, resumable
lerobot-bgr collect --env bgr_point --task train --episodes 80 --root "$DATA" --repo-id local/point_demos --workers 2

# 2. the diffusion base policy and the value head, on the same demos
lerobot-train --policy.type=diffusion --dataset.repo_id=local/point_demos --dataset.root="$DATA" \
  --policy.device=cpu --policy.push_to_hub=false --output_dir="$OUT/base" --steps=1500 --batch_size=64 \
  --num_workers=0 --save_freq=1500 --env_eval_freq=0 --wandb.enable=false \
  --policy.horizon=16 --policy.n_action_steps=8 --policy.down_dims='[32,64,128]' \
  --policy.pretrained_backbone_weights=null --policy.use_group_norm=true \
  --policy.noise_scheduler_type=DDIM --policy.num_inference_steps=10 --policy.optimizer_lr=1e-4 \
  --policy.normalization_mapping='{"STATE": "MIN_MAX", "ENV": "MIN_MAX", "ACTION": "MIN_MAX", "VISUAL": "MEAN_STD"}'
lerobot-train --policy.type=bgr_value --dataset.repo_id=local/point_demos --dataset.root="$DATA" \
  --policy.device=cpu --policy.push_to_hub=false --output_dir="$OUT/value" --steps=600 --batch_size=64 \
  --num_workers=0 --save_freq=600 --env_eval_freq=0 --wandb.enable=false \
  --policy.value_inputs=state --policy.hidden_dims='[128,128]' --policy.dropout=0.0 --policy.optimizer_lr=1e-3

BASE=$OUT/base/checkpoints/last/pretrained_model
VALUE=$OUT/value/checkpoints/last/pretrained_model

# 3. does the value head track progress, and would the monitor fire on good demos?
lerobot-bgr value-report --value-path "$VALUE" --repo-id local/point_demos --root "$DATA" \
  --episodes 76 77 78 79 --k 8 --out "$OUT/value_report"

# 4. bgr vs the bare base policy on the test variant (2 of 4 goals behind an invisible wall)
#    The action space (2-D absolute targets) and the recovery's home (the demos' mean start, recorded by the
#    value head) need no flags; the monitor looks back k=8 steps on this short task.
for MODE in base bgr; do
  lerobot-eval --policy.type=bgr --policy.base_policy_path="$BASE" --policy.value_policy_path="$VALUE" \
    --policy.mode=$MODE --policy.action_space.type=absolute_ee --policy.k=8 --policy.device=cpu --env.type=bgr_point --env.task=test \
    --eval.n_episodes=20 --eval.batch_size=10 --eval.use_async_envs=false --output_dir="$OUT/eval_$MODE"
  python -c "import json,sys; print('$MODE', json.load(open('$OUT/eval_$MODE/eval_info.json'))['overall']['pc_success'], '% success')"
done
