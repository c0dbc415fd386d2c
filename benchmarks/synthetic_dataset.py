"""A small Lift-shaped dataset in robomimic's layout, written without the simulator (for machines without robosuite).

    python benchmarks/synthetic_dataset.py OUT.hdf5 [--demos 20] [--length 50] [--image-size 84] [--no-images]

What robosuite would record for Lift, in shape and dtype only: low-dim `robot0_eef_pos` (3),
`robot0_eef_quat` (4), `robot0_gripper_qpos` (2), `object` (10), and unless `--no-images` the
front and wrist cameras `agentview_image` / `robot0_eye_in_hand_image` (uint8 H x W x 3); 7-dim
actions in [-1, 1]; 32-dim states; `train` / `valid` filter keys (90 / 10). The values are smooth
random walks (images: a moving bright square on noise), seeded, so a file is the same every time.
Nothing in it can be rolled out or learned from: it is for throughput and resume checks only
(`benchmarks/gpu_check.sh`). `env_args` names Lift (robosuite 1.5.2), so the file validates
and trains like a real one; `data.attrs["generator"]` says it is synthetic.
Last line: `synthetic: path=P demos=N samples=S images=yes|no`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from demolearn.data.hdf5_io import DatasetWriter

LOW_DIM = {"robot0_eef_pos": 3, "robot0_eef_quat": 4, "robot0_gripper_qpos": 2, "object": 10}
CAMERAS = ("agentview", "robot0_eye_in_hand")
STATE_DIM = 32
ACTION_DIM = 7


def env_args(image_size: int, cameras: tuple[str, ...]) -> dict[str, object]:
    """Lift's robomimic env metadata, as `demolearn generate` records it (the controller left to defaults)."""
    return {
        "env_name": "Lift",
        "type": 1,
        "env_version": "1.5.2",
        "env_kwargs": {
            "robots": ["Panda"],
            "has_renderer": False,
            "has_offscreen_renderer": bool(cameras),
            "ignore_done": True,
            "use_object_obs": True,
            "use_camera_obs": bool(cameras),
            "control_freq": 20,
            "reward_shaping": False,
            "camera_names": list(cameras) or ["agentview"],
            "camera_heights": image_size,
            "camera_widths": image_size,
            "camera_depths": False,
        },
        "render": {"reflections": False},
        "object_layout": "robosuite_1_5",
    }


def _walk(rng: np.random.Generator, n: int, dim: int, scale: float) -> np.ndarray:
    return np.cumsum(rng.normal(0.0, scale, size=(n, dim)), axis=0)


def _images(rng: np.random.Generator, n: int, size: int) -> np.ndarray:
    """(n, size, size, 3) uint8: noise with a bright square that drifts across the frame."""
    frames = rng.integers(0, 64, size=(n, size, size, 3), dtype=np.uint8)
    side = max(2, size // 6)
    pos = np.clip(size / 2 + _walk(rng, n, 2, size / 40), 0, size - side).astype(int)
    for t, (r, c) in enumerate(pos):
        frames[t, r : r + side, c : c + side] = (230, 200, 40)
    return frames


def write(out: Path, *, demos: int, length: int, image_size: int, images: bool, seed: int = 0) -> Path:
    rng = np.random.default_rng(seed)
    cameras = CAMERAS if images else ()
    with DatasetWriter(
        out,
        env_args(image_size, cameras),
        attrs={
            "generator": "benchmarks/synthetic_dataset.py (no simulator)",
            "task": "lift",
            "dataset_type": "ph",
            "seed": seed,
        },
    ) as w:
        names = []
        for _ in range(demos):
            obs = {key: _walk(rng, length + 1, dim, 0.01) for key, dim in LOW_DIM.items()}
            for cam in cameras:
                obs[f"{cam}_image"] = _images(rng, length + 1, image_size)
            rewards = np.zeros(length)
            rewards[-1] = 1.0
            names.append(
                w.add(
                    actions=np.clip(_walk(rng, length, ACTION_DIM, 0.1), -1, 1),
                    states=_walk(rng, length, STATE_DIM, 0.01),
                    obs={k: v[:-1] for k, v in obs.items()},
                    next_obs={k: v[1:] for k, v in obs.items()},
                    rewards=rewards,
                    dones=(rewards > 0).astype(np.int64),
                    model_xml="",
                    attrs={"success": True},
                )
            )
        n_valid = max(1, demos // 10) if demos > 1 else 0
        w.set_mask("train", names[n_valid:])
        if n_valid:
            w.set_mask("valid", names[:n_valid])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--demos", type=int, default=20)
    ap.add_argument("--length", type=int, default=50)
    ap.add_argument("--image-size", type=int, default=84)
    ap.add_argument("--no-images", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    write(
        args.out,
        demos=args.demos,
        length=args.length,
        image_size=args.image_size,
        images=not args.no_images,
        seed=args.seed,
    )
    print(
        f"synthetic: path={args.out} demos={args.demos} samples={args.demos * args.length} "
        f"images={'no' if args.no_images else 'yes'}"
    )


if __name__ == "__main__":
    main()
