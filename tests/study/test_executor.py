"""`make_executor`: the one factory of `study run --executor` and of the driver's local default."""

from __future__ import annotations

import pytest

from demolearn.errors import DemolearnError
from demolearn.study.executor import ExecutorKind, InlineExecutor, ProcessExecutor, make_executor


def test_the_local_default_is_inline_for_one_run_and_processes_for_more() -> None:
    assert isinstance(make_executor(1), InlineExecutor)
    assert isinstance(make_executor(3), ProcessExecutor)
    assert isinstance(make_executor(1, ExecutorKind.PROCESS), ProcessExecutor)
    assert isinstance(make_executor(1, "inline"), InlineExecutor)


def test_inline_refuses_parallel_runs_and_an_unknown_kind_is_one_line() -> None:
    with pytest.raises(DemolearnError, match="--max-parallel 2 with --executor inline"):
        make_executor(2, ExecutorKind.INLINE)
    with pytest.raises(DemolearnError, match=r"--executor dask .*\['ray', 'process', 'inline'\]"):
        make_executor(1, "dask")
