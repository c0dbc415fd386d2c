"""Per-epoch metrics as JSON lines (`log.jsonl`) and TensorBoard scalars (`tb/`)."""

from __future__ import annotations

import json
import time
from pathlib import Path


class RunLogger:
    def __init__(self, run_dir: Path, resume: bool = False) -> None:
        self.path = run_dir / "log.jsonl"
        self._file = self.path.open("a" if resume else "w")
        self._tb = None
        try:
            from torch.utils.tensorboard import SummaryWriter

            self._tb = SummaryWriter(str(run_dir / "tb"))
        except ImportError:  # tensorboard is a declared dependency; keep JSON logs if it is missing
            self._tb = None

    def log(self, epoch: int, metrics: dict[str, float]) -> None:
        self._file.write(json.dumps({"epoch": epoch, "time": time.time(), **metrics}) + "\n")
        self._file.flush()
        if self._tb is not None:
            for k, v in metrics.items():
                self._tb.add_scalar(k, v, epoch)
            self._tb.flush()

    def close(self) -> None:
        self._file.close()
        if self._tb is not None:
            self._tb.close()
