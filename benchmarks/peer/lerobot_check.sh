#!/usr/bin/env bash
# lerobot_check.sh - load a LeRobot v3.0 dataset folder with the real `lerobot` library, offline.
#
# Usage: lerobot_check.sh DATASET_DIR      (e.g. what `demolearn dataset export-lerobot` wrote)
#        lerobot_check.sh --setup          (only create/fill the venv, then exit)
#
# What it does, with lerobot's own classes (no network: HF_HUB_OFFLINE=1, a local root=):
#   LeRobotDatasetMetadata(repo_id, root=DIR) and LeRobotDataset(repo_id, root=DIR, video_backend=...)
#   print: lerobot / torch versions and the video backend; episodes, frames, fps, tasks and features;
#   the policy features lerobot derives (dataset_to_policy_features); each episode's frame range;
#   the first, a middle and the last frame (every key: shape, dtype, and the first values of vectors);
#   a DataLoader pass over the whole dataset (batch 64) with delta_timestamps on `action` (the
#   current and next two steps, padded at episode ends), so that every frame, and every video
#   frame, is decoded once.
# Stdout: that report. Exit status 0 on success; on failure, lerobot's traceback and status != 0.
#
# Environment:
#   PEER_VENV      venv path (default ~/.cache/lerobot-peer-venv). Created and filled on first use
#                  (needs pip access to PyPI); a complete one is reused as is.
#   PEER_PYTHON    interpreter for a new venv (default python3.11, else python3)
#   VIDEO_BACKEND  lerobot's video decoder: pyav (default) or torchcodec
#   REPO_ID        the repo_id lerobot is given (default local/<folder name>; nothing is fetched)
#
# Install (one time), all from PyPI through pip, as light as it goes on a CPU-only machine:
#   1. torch==2.10.0 and torchvision==0.25.0: lerobot 0.4.4 requires torch >= 2.2.1, < 2.11 and
#      torchvision < 0.26 (demolearn's venv has torch 2.14, hence this separate venv). PyPI's Linux
#      torch wheels are CUDA builds and `import torch` preloads the CUDA libraries even on a CPU-only
#      machine, so the nvidia-* wheels come too (about 3 GB; tried: torch --no-deps fails at import
#      with "libcublasLt.so.*[0-9] not found").
#   2. lerobot==0.4.4 with --no-deps, then only what `lerobot.datasets.lerobot_dataset` imports,
#      within lerobot's own bounds (LEROBOT_DEPS below): datasets (pandas, pyarrow, fsspec come with
#      it), huggingface-hub, accelerate (lerobot.utils.utils imports it), av (PyAV, the decoder this
#      check uses), packaging, pillow. Left out: lerobot's robot, policy-training and logging
#      dependencies (wandb, rerun-sdk, diffusers, opencv, pynput, pyserial, gymnasium, draccus, cmake),
#      none of which the dataset classes import, and torchcodec (LeRobot's default decoder when
#      installed; it needs FFmpeg's shared libraries from the system): without it lerobot falls back
#      to PyAV, which it also reads the videos with when VIDEO_BACKEND=pyav is given explicitly.
set -euo pipefail

prog=$(basename "$0")
die() { echo "$prog: $*" >&2; exit 2; }

LEROBOT_SPEC="lerobot==0.4.4"
TORCH_SPEC="torch==2.10.0"
TORCHVISION_SPEC="torchvision==0.25.0"
LEROBOT_DEPS=("datasets>=4.0.0,<5.0.0" "huggingface-hub>=0.34.2,<0.36.0" "accelerate>=1.10.0,<2.0.0"
              "av>=15.0.0,<16.0.0" "packaging>=24.2,<26.0" "pillow")

SETUP_ONLY=0
if [ $# -eq 1 ] && [ "$1" = --setup ]; then
  SETUP_ONLY=1
elif [ $# -ne 1 ]; then
  echo "usage: $prog DATASET_DIR | --setup" >&2
  exit 2
else
  [ -d "$1" ] || die "not a folder: $1"
  [ -f "$1/meta/info.json" ] || die "no meta/info.json in $1: not a LeRobot dataset"
  ROOT=$(cd "$1" && pwd -P)
fi

VENV=${PEER_VENV:-${XDG_CACHE_HOME:-$HOME/.cache}/lerobot-peer-venv}
case "$VENV" in /*) ;; *) VENV=$PWD/$VENV ;; esac
PY=$VENV/bin/python
STAMP_WANT="$LEROBOT_SPEC $TORCH_SPEC $TORCHVISION_SPEC ${LEROBOT_DEPS[*]} v1"
STAMP=$VENV/.lerobot_check_installed

install_venv() {
  local pyexe=${PEER_PYTHON:-} t0 ilog
  if [ -z "$pyexe" ]; then
    if command -v python3.11 >/dev/null 2>&1; then pyexe=python3.11; else pyexe=python3; fi
  fi
  t0=$(date +%s)
  mkdir -p "$(dirname "$VENV")"
  [ -x "$PY" ] || "$pyexe" -m venv "$VENV" || die "could not create venv at $VENV with $pyexe"
  ilog=$VENV/lerobot_check_install.log
  echo "$prog: installing $LEROBOT_SPEC with $TORCH_SPEC into $VENV (one time)" >&2
  {
    "$PY" -m pip install --disable-pip-version-check "$TORCH_SPEC" "$TORCHVISION_SPEC" &&
    "$PY" -m pip install --disable-pip-version-check --no-deps "$LEROBOT_SPEC" &&
    "$PY" -m pip install --disable-pip-version-check "$TORCH_SPEC" "$TORCHVISION_SPEC" "${LEROBOT_DEPS[@]}"
  } >"$ilog" 2>&1 || { tail -n 30 "$ilog" >&2; die "pip install failed (full log: $ilog)"; }
  (cd / && "$PY" -c "import torch, lerobot; from lerobot.datasets.lerobot_dataset import LeRobotDataset; print('import check ok: lerobot', lerobot.__version__, 'torch', torch.__version__)") >>"$ilog" 2>&1 \
    || { tail -n 30 "$ilog" >&2; die "import check failed (log: $ilog)"; }
  "$PY" -m pip freeze --disable-pip-version-check >"$VENV/lerobot_check_freeze.txt" 2>/dev/null || true
  echo "$STAMP_WANT" >"$STAMP"
  echo "$prog: venv ready in $(( $(date +%s) - t0 ))s, size $(du -sm "$VENV" | cut -f1) MB: $VENV" >&2
}

if [ ! -x "$PY" ] || [ ! -f "$STAMP" ] || [ "$(cat "$STAMP")" != "$STAMP_WANT" ]; then
  install_venv
fi
[ "$SETUP_ONLY" -eq 0 ] || exit 0

# Offline, and lerobot's / datasets' caches in a temporary folder (nothing written beside the data).
CACHE=$(mktemp -d "${TMPDIR:-/tmp}/lerobot_check.XXXXXX")
trap 'rm -rf "$CACHE"' EXIT
export HF_HUB_OFFLINE=1 HF_DATASETS_OFFLINE=1 HF_HOME=$CACHE/hf HF_LEROBOT_HOME=$CACHE/lerobot
export TOKENIZERS_PARALLELISM=false

cd "$CACHE" && "$PY" - "$ROOT" "${REPO_ID:-local/$(basename "$ROOT")}" "${VIDEO_BACKEND:-pyav}" <<'PYEOF'
import sys

import numpy as np
import torch

import lerobot
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
from lerobot.datasets.utils import dataset_to_policy_features

root, repo_id, backend = sys.argv[1:4]
torch.set_num_threads(1)
meta = LeRobotDatasetMetadata(repo_id, root=root)
print(f"lerobot-{lerobot.__version__} torch-{torch.__version__} video_backend={backend}")
print(f"root={root} codebase_version={meta.info['codebase_version']} robot_type={meta.robot_type}")
print(f"episodes={meta.total_episodes} frames={meta.total_frames} fps={meta.fps} tasks={list(meta.tasks.index)}")
for key, ft in meta.features.items():
    print(f"  feature {key}: dtype={ft['dtype']} shape={tuple(ft['shape'])}"
          + (f" codec={ft['info'].get('video.codec')}" if ft.get("info") else ""))
for key, pf in dataset_to_policy_features(meta.features).items():
    print(f"  policy feature {key}: {pf.type.name} {tuple(pf.shape)}")
print(f"  stats: {sorted(meta.stats)}")

ds = LeRobotDataset(repo_id, root=root, video_backend=backend)
print(f"LeRobotDataset: len={len(ds)} num_frames={ds.num_frames} num_episodes={ds.num_episodes} "
      f"camera_keys={ds.meta.camera_keys}")
for i in range(meta.total_episodes):
    ep = meta.episodes[i]
    print(f"  episode {i}: frames {ep['dataset_from_index']}..{ep['dataset_to_index'] - 1} "
          f"(length {ep['length']}, tasks {ep['tasks']})")
for idx in (0, len(ds) // 2, len(ds) - 1):
    item = ds[idx]
    print(f"sample[{idx}]: episode {int(item['episode_index'])} frame {int(item['frame_index'])} "
          f"t={float(item['timestamp']):.3f} task={item['task']!r}")
    for key, v in item.items():
        if isinstance(v, torch.Tensor) and key not in ("episode_index", "frame_index", "timestamp", "index",
                                                       "task_index"):
            head = np.array2string(v.flatten()[:6].numpy(), precision=4, separator=", ")
            print(f"    {key}: shape={tuple(v.shape)} dtype={v.dtype} first={head}")

fps = meta.fps
ds = LeRobotDataset(repo_id, root=root, video_backend=backend,
                    delta_timestamps={"action": [0.0, 1 / fps, 2 / fps]})
loader = torch.utils.data.DataLoader(ds, batch_size=64, shuffle=False, num_workers=0)
seen, pads, lows, highs = 0, 0, [], []
for batch in loader:
    seen += len(batch["index"])
    pads += int(batch["action_is_pad"].sum())
    for key in ds.meta.camera_keys:
        lows.append(float(batch[key].min()))
        highs.append(float(batch[key].max()))
assert seen == meta.total_frames, (seen, meta.total_frames)
print(f"DataLoader: {seen} frames in batches of 64, action chunk (3,) with {pads} padded steps "
      f"(expected {3 * meta.total_episodes})" + (f", images in [{min(lows):.3f}, {max(highs):.3f}]" if lows else ""))
print("ok")
PYEOF
