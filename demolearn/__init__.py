"""demolearn: learning robot manipulation policies from offline demonstrations."""

from __future__ import annotations

import demolearn.envs  # noqa: F401  (sets MUJOCO_GL and quiets robosuite before anything imports it)

__version__ = "0.1.0"
