"""`dataset convert-layout`: rewrite a file's `object` observations in another layout.

The layouts are `envs.object_layout`'s (robosuite <= 1.4 `legacy`, robosuite 1.5's own). The
input is copied to a temp sibling of the output, `obs/object` and `next_obs/object` of every demo
are permuted (and Lift's relative position negated) there, the layout is recorded in
`env_args["object_layout"]`, and the copy is synced and renamed into place: the input is never
touched and the output is either absent or complete.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import h5py

from demolearn.data.hdf5_io import list_demos, open_dataset, read_env_args
from demolearn.envs.object_layout import LAYOUT_FIELD, ObjectLayout, conversion, layout_of
from demolearn.errors import DemolearnError
from demolearn.fileio import check_output, fsync_path
from demolearn.progress import progress


def dataset_layout(path: str | Path) -> ObjectLayout:
    with open_dataset(Path(path)) as f:
        return layout_of(read_env_args(f), path=path)


def convert_layout(
    src: str | Path,
    out: str | Path,
    to: ObjectLayout,
    *,
    source: ObjectLayout | None = None,
    force: bool = False,
    show_progress: bool = True,
) -> dict[str, Any]:
    """Write `out`: `src` with `object` in layout `to`. `source` overrides the layout `src` is stamped with."""
    src, out = Path(src), Path(out)
    if src.exists() and out.exists() and src.resolve() == out.resolve():
        raise DemolearnError("the output is the input", "write the converted dataset to a new file", path=out)
    check_output(out, force=force)
    with open_dataset(src) as f:
        env_args = read_env_args(f)
        if env_args is None or "env_name" not in env_args:
            raise DemolearnError(
                "has no env metadata: the task, and so the layout, is unknown",
                "convert a file with data.attrs['env_args']",
                path=src,
                key="data/env_args",
            )
        stamped = layout_of(env_args, path=src)
        names = list_demos(f)
        has_object = any("object" in f["data"][n].get(g, {}) for n in names for g in ("obs", "next_obs"))
    from_layout = source or stamped
    index, sign = conversion(env_args["env_name"], from_layout, to)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    bar = progress(total=len(names), desc="convert-layout", enabled=show_progress)
    try:
        shutil.copyfile(src, tmp)
        with h5py.File(tmp, "r+") as f:
            for name in names:
                for group in ("obs", "next_obs"):
                    grp = f["data"][name].get(group)
                    if grp is None or "object" not in grp:
                        continue
                    values = grp["object"][()]
                    if values.ndim != 2 or values.shape[1] != len(index):
                        raise DemolearnError(
                            f"object observations have shape {values.shape}, "
                            f"{env_args['env_name']}'s are (T, {len(index)})",
                            "convert a file of this task",
                            path=src,
                            key=f"data/{name}/{group}/object",
                        )
                    grp["object"][...] = (values[:, index] * sign).astype(values.dtype, copy=False)
                bar.update(1)
            f["data"].attrs["env_args"] = json.dumps({**env_args, LAYOUT_FIELD: to.value})
            f.flush()
        fsync_path(tmp)
        os.replace(tmp, out)
        fsync_path(out.parent)
    except BaseException:
        bar.close()
        tmp.unlink(missing_ok=True)
        raise
    bar.close()
    return {
        "path": out,
        "num_demos": len(names),
        "from": from_layout.value,
        "to": to.value,
        "stamped": stamped.value,
        "rewritten": has_object and from_layout is not to,
    }
