"""Simulator boundary. Importing it sets offscreen rendering defaults and quiets robosuite.

Importing any module of `envs/` (or `demolearn` itself) runs this first, so this is the one
place `MUJOCO_GL` is defaulted."""

from __future__ import annotations

import logging
import os

os.environ.setdefault("MUJOCO_GL", "egl")
if os.environ["MUJOCO_GL"] == "egl":
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")


def _robosuite_filter(record: logging.LogRecord) -> bool:
    return record.levelno >= logging.ERROR


# robosuite logs its set-up chatter (macro file, optional robots, unused controller parts) at
# WARNING on every import and env construction; keep errors only.
logging.getLogger("robosuite_logs").addFilter(_robosuite_filter)
