#!/usr/bin/env bash
# Keeps what the README's tables and figures are read from in git, so that a lost runs/ folder does not take the
# evidence with it: every run's config and scalar logs (rewardpipe train), result.json (adapt), log.csv and valid.csv
# (pretrain) and, with --inits, each pretrain run's final meta-init (about 1 MB; Meta-SGD's learned step sizes beside it,
# which adapt reads with learned_lr=true). Checkpoints and buffers stay out.
# The archive mirrors runs/, so the README's commands read it with runs/ replaced by docs/results/.
#   bash scripts/archive_runs.sh runs/sac-feedback-n10 runs/meta-full/adapt
#   bash scripts/archive_runs.sh --inits runs/meta-full/pretrain
# Run it from the repository root (paths are the caller's); ARCHIVE=<folder> writes elsewhere.
set -euo pipefail
ARCHIVE=${ARCHIVE:-docs/results}
patterns=(-name config.yaml -o -name result.json -o -name log.csv -o -name valid.csv -o -path '*/logs/scalars/*.csv')
if [ "${1:-}" = "--inits" ]; then
  shift
  patterns+=(-o -path '*/pretrain/*/reward_ensemble.safetensors' -o -path '*/pretrain/*/inner_lrs.safetensors')
fi
[ $# -gt 0 ] || { echo "usage: scripts/archive_runs.sh [--inits] runs/<folder>..." >&2; exit 2; }
for folder in "$@"; do
  case "$folder" in
    runs/*) ;;
    *) echo "scripts/archive_runs.sh: $folder is not under runs/; give folders of runs/" >&2; exit 2 ;;
  esac
  [ -d "$folder" ] || { echo "scripts/archive_runs.sh: no folder $folder" >&2; exit 2; }
  # Hydra's own copies (.hydra/, multirun/) and the checkpoints' folders are not evidence.
  find "$folder" \( -name .hydra -o -name checkpoints -o -name inits -o -name '*multirun*' \) -prune -o \
      -type f \( "${patterns[@]}" \) -print |
    while IFS= read -r file; do
      target="$ARCHIVE/${file#runs/}"
      mkdir -p "$(dirname "$target")"
      cp -p "$file" "$target"
    done
done
du -sh "$ARCHIVE"
