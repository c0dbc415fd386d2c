"""Progress bars for long work (tqdm on stderr; silent when disabled or not a terminal-like run)."""

from __future__ import annotations

import os
import sys
from typing import Any

from tqdm import tqdm


def progress(total: int | None = None, desc: str = "", enabled: bool = True, **kwargs: Any) -> tqdm:
    disable = not enabled or os.environ.get("DEMOLEARN_NO_PROGRESS") == "1"
    return tqdm(total=total, desc=desc, disable=disable, file=sys.stderr, dynamic_ncols=True, mininterval=1.0, **kwargs)
