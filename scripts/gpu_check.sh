#!/usr/bin/env bash
# The prepared GPU check (docs/gpu.md): one call on a machine with a CUDA GPU, under 8 minutes; without CUDA
# its CPU fallback (tiny grid, few steps), which CI's smoke stage runs so that the script cannot rot.
#   bash scripts/gpu_check.sh [OUT_DIR]      (default gpu_check_out/)
# Writes OUT_DIR/gpu_check.json and OUT_DIR/gpu_check.md; exit 1 when a part failed or broke a tolerance.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT="${1:-gpu_check_out}"
PY="${PYTHON:-}"
if [ -z "$PY" ]; then
  if [ -x .venv/bin/python ]; then PY=.venv/bin/python; else PY=python3; fi
fi
"$PY" -c "import torch; print('torch', torch.__version__, '| cuda', torch.cuda.is_available(), '| gpus', torch.cuda.device_count())"
command -v nvidia-smi >/dev/null 2>&1 && nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader || true
# hard stop at 7.5 minutes: the session's device call must come back with its files
exec timeout --signal=INT 450 "$PY" -m opencood_radar bench --gpu-check "$OUT"
