#!/usr/bin/env bash
# On a machine with a GPU: short PPO, SAC, pretrain and adapt jobs with device=cuda and device=cpu side by side.
# Each job must finish with finite losses (checked from its logs); the script prints frames/s (train) and seconds
# (pretrain, adapt) per device, then, as its last line, one JSON object with the figures.
#   bash benchmarks/gpu_check.sh            # ~5 minutes; OUT=/tmp/gpu_check to keep the runs elsewhere
#   DEVICES=cpu bash benchmarks/gpu_check.sh   # the same jobs on the CPU only (checks the script without a GPU)
# With cuda in DEVICES, the CUDA tests (tests/test_devices.py: a run trained on the GPU resumes on the CPU) run first.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
OUT=${OUT:-runs/gpu_check}
DEVICES=${DEVICES:-cuda cpu}
export MUJOCO_GL=${MUJOCO_GL:-egl}
if [[ " $DEVICES " == *" cuda "* ]]; then
  "$PY" -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 'gpu_check: no CUDA GPU on this machine')"
  "$PY" -m pytest -q tests/test_devices.py
fi
rm -rf "$OUT" && mkdir -p "$OUT"
RP="$PY -m pipeline.cli"
# a small preference set: two training tasks, one valid task, one goal each, 100-step episodes
$RP dataset root="$OUT/set" "train_tasks=[reach-v3,push-v3]" "valid_tasks=[drawer-open-v3]" num_goals=1 \
    max_episode_steps=100 num_workers=1 progress=false > "$OUT/dataset.log"
for device in $DEVICES; do
  /usr/bin/time -f %e -o "$OUT/ppo-$device.s" $RP train device=$device env.task=reach-v3 collector.total_frames=8192 \
      eval.every_frames=0 progress=false run_dir="$OUT/ppo-$device"
  /usr/bin/time -f %e -o "$OUT/sac-$device.s" $RP train learner=sac device=$device env.task=reach-v3 \
      collector.total_frames=4000 collector.init_random_frames=1000 eval.every_frames=0 progress=false run_dir="$OUT/sac-$device"
  /usr/bin/time -f %e -o "$OUT/pretrain-$device.s" $RP pretrain device=$device dataset_root="$OUT/set" pairs_per_task=200 \
      outer_steps=40 tasks_per_step=2 valid_every=20 valid_heldout_pairs=100 checkpoint_every=20 progress=false \
      out="$OUT/pretrain-$device"
  /usr/bin/time -f %e -o "$OUT/adapt-$device.s" $RP adapt device=$device dataset_root="$OUT/set" task=drawer-open-v3 \
      init="$OUT/pretrain-$device/reward_ensemble.safetensors" num_candidates=200 num_queries=25 num_heldout_pairs=100 \
      out="$OUT/adapt-$device"
done
"$PY" - "$OUT" $DEVICES <<'EOF'
"""Check every job's losses are finite and print the figures; the last line is one JSON object."""
import csv, json, math, sys
from pathlib import Path

out, devices = Path(sys.argv[1]), sys.argv[2:]
def last(run, metric):
    rows = list(csv.reader((out / run / "logs" / "scalars" / f"{metric}.csv").open()))
    values = [float(value) for _, value in rows]
    assert values and all(math.isfinite(v) for v in values), f"{run}: {metric} is not finite"
    return values[-1]
summary = {}
for device in devices:
    last(f"ppo-{device}", "train/loss_objective"), last(f"sac-{device}", "train/loss_qvalue")
    pretrain = list(csv.DictReader((out / f"pretrain-{device}" / "log.csv").open()))
    assert pretrain and all(math.isfinite(float(v)) for row in pretrain for k, v in row.items() if "loss" in k), "pretrain"
    result = json.loads((out / f"adapt-{device}" / "result.json").read_text())
    assert math.isfinite(result["post_adaptation/accuracy"]), "adapt"
    summary |= {f"ppo_fps_{device}": round(last(f"ppo-{device}", "time/fps")),
                f"sac_fps_{device}": round(last(f"sac-{device}", "time/fps")),
                **{f"{job}_s_{device}": float((out / f"{job}-{device}.s").read_text()) for job in ("pretrain", "adapt")},
                f"adapt_accuracy_{device}": round(result["post_adaptation/accuracy"], 3)}
for job in ("ppo_fps", "sac_fps", "pretrain_s", "adapt_s"):
    print(f"{job:12s}", *(f"{device} {summary[f'{job}_{device}']:>9}" for device in devices))
print(json.dumps({"finite_losses": True, **summary}))
EOF
