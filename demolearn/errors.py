"""One exception type for bad input: the CLI prints its message as one line and exits with 2."""

from __future__ import annotations


class DemolearnError(Exception):
    """Bad input or configuration. The message names the file, the key and the fix."""

    exit_code = 2

    def __init__(self, what: str, fix: str | None = None, *, path: object = None, key: str | None = None):
        parts = []
        if path is not None:
            parts.append(str(path))
        if key is not None:
            parts.append(f"key '{key}'")
        head = ": ".join(parts)
        msg = f"{head}: {what}" if head else what
        if fix:
            msg += f" (fix: {fix})"
        super().__init__(msg)


class WorkerError(DemolearnError):
    """A worker process died, crashed or hung. The message names the worker, its task and what happened;
    the CLI prints it as one line and exits with 1 (the input was fine, the run failed)."""

    exit_code = 1
