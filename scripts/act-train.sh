#!/usr/bin/env bash
# LeRobot's own ACT on the ten-task near-camera demonstrations (issue #14), through lerobot-train,
# holding out the episodes the crt_pixel_mt checkpoint was validated on. A fresh run:
#   crt-vla-merge runs/vla/mt10near-data runs/vla/mt10near-data-a runs/vla/mt10near-data-b \
#       --repo-id crt/metaworld-mt10near \
#       --held-out-as sim-bridge/checkpoints/metaworld-mt10near/provenance/training.json
#   scripts/act-train.sh runs/vla/act-mt10near STEPS
# Again with the same OUT to resume from its last checkpoint (LeRobot's --resume).
set -euo pipefail
out=${1:?usage: act-train.sh OUT STEPS}
steps=${2:?usage: act-train.sh OUT STEPS}
data=${DATA:-runs/vla/mt10near-data}
venv=${VENV:-.venv}
export HF_HUB_OFFLINE=1
if [[ -f "$out/checkpoints/last/pretrained_model/train_config.json" ]]; then
    exec "$venv/bin/lerobot-train" --resume=true \
        --config_path="$out/checkpoints/last/pretrained_model/train_config.json"
fi
# The backbone learns from scratch (no pretrained weights may be fetched), so the learning rate is
# ten times ACT's default, which assumes an ImageNet ResNet. ACT's lr is constant: any checkpoint
# is a point on one curve, and a stopped run loses nothing but the steps after its last save.
exec "$venv/bin/lerobot-train" \
    --dataset.repo_id=crt/metaworld-mt10near --dataset.root="$data" \
    --dataset.episodes="$("$venv/bin/crt-vla-merge" "$data" --train-episodes)" \
    --policy.type=act --policy.device=cpu --policy.push_to_hub=false \
    --policy.pretrained_backbone_weights=null \
    --policy.chunk_size=20 --policy.n_action_steps=20 \
    --policy.dim_model=256 --policy.dim_feedforward=1024 \
    --policy.optimizer_lr=1e-4 --policy.optimizer_lr_backbone=1e-4 \
    --batch_size=16 --steps="$steps" --save_freq=1000 --log_freq=50 \
    --num_workers=0 --wandb.enable=false --seed=0 \
    --output_dir="$out"
