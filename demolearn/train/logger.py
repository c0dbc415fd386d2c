"""Per-epoch metrics as JSON lines (`log.jsonl`) and TensorBoard scalars (`tb/`).

Non-finite values are written as null (JSON has no NaN). A resumed run opens TensorBoard with
`purge_step` at its first epoch, so readers drop what a killed process logged after its last
checkpoint; `RunFolder.rewind` does the same for `log.jsonl`.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from demolearn.train.run_folder import read_run
from demolearn.train.state import strict_json


class RunLogger:
    def __init__(self, run_dir: Path, first_epoch: int = 1) -> None:
        record = read_run(run_dir)
        self.path = record.log_path
        self._file = self.path.open("a")
        self._tb = None
        try:
            from torch.utils.tensorboard import SummaryWriter

            self._tb = SummaryWriter(str(record.tb_dir), purge_step=first_epoch if first_epoch > 1 else None)
        except ImportError:  # tensorboard is a declared dependency; keep JSON logs if it is missing
            self._tb = None

    def log(self, epoch: int, metrics: dict[str, float]) -> None:
        self._file.write(strict_json({"epoch": epoch, "time": time.time(), **metrics}) + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())
        if self._tb is not None:
            for k, v in metrics.items():
                self._tb.add_scalar(k, v, epoch)
            self._tb.flush()

    def close(self) -> None:
        self._file.close()
        if self._tb is not None:
            self._tb.close()
