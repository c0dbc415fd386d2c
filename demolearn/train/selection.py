"""Policy selection (paper section 4.4): best success, lowest validation loss, last."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # annotations only: the study layer reads `early_stop` without importing torch
    from demolearn.train.state import History


def summarize(history: History, *, rollouts: bool) -> dict[str, Any]:
    """The summary of a run's history: each criterion's selected epoch and its success rate.

    A non-finite validation loss is never the lowest (it is reported as null)."""
    success = {k: float(v) for k, v in history.success.items()}
    valid = {k: float(v) for k, v in history.valid_loss.items()}
    train_loss = {k: float(v) for k, v in history.train_loss.items()}
    out: dict[str, Any] = {
        "success_by_epoch": {str(k): v for k, v in sorted(success.items())},
        "valid_loss_by_epoch": {str(k): v for k, v in sorted(valid.items())},
        "train_loss_by_epoch": {str(k): v for k, v in sorted(train_loss.items())},
        "last_epoch": max(train_loss) if train_loss else 0,
    }
    if success:
        best_epoch = max(success, key=lambda e: (success[e], -e))
        last_epoch = max(success)
        out.update(
            best_success_rate=success[best_epoch],
            best_epoch=best_epoch,
            last_success_rate=success[last_epoch],
            last_eval_epoch=last_epoch,
        )
        evaluated_with_loss = [e for e in success if e in valid and math.isfinite(valid[e])]
        if evaluated_with_loss:
            low = min(evaluated_with_loss, key=lambda e: (valid[e], e))
            out.update(lowest_valid_loss_success_rate=success[low], lowest_valid_loss_epoch=low)
        else:
            out.update(lowest_valid_loss_success_rate=None, lowest_valid_loss_epoch=None)
    else:
        out.update(
            best_success_rate=None,
            best_epoch=None,
            last_success_rate=None,
            last_eval_epoch=None,
            lowest_valid_loss_success_rate=None,
            lowest_valid_loss_epoch=None,
        )
    out["rollouts"] = rollouts
    return out


def stop_reason(patience: int, min_epochs: int, history: History, epoch: int) -> str | None:
    """Why a run with early stopping (`TrainConfig.patience`) ends after `epoch`, or None.

    Decided at evaluated epochs from `min_epochs` on: "solved" once the best success rate is
    100%, "patience" once `patience` evaluations have followed the best one (the earliest of the
    highest) without beating it. A function of the history alone, so a resumed run stops where
    an uninterrupted one would."""
    return early_stop(patience, min_epochs, history.success, epoch)


def early_stop(patience: int, min_epochs: int, success_by_epoch: Mapping[int, float], epoch: int) -> str | None:
    """`stop_reason` on the evaluated epochs' success rates alone (a run's log read back, say)."""
    if patience <= 0 or epoch < min_epochs or epoch not in success_by_epoch:
        return None
    success = {e: v for e, v in success_by_epoch.items() if e <= epoch}
    best = max(success, key=lambda e: (success[e], -e))
    if success[best] >= 1.0:
        return "solved"
    if sum(1 for e in success if e > best) >= patience:
        return "patience"
    return None
