"""`dataset extract-obs`: regenerate observations, rewards and dones from recorded states.

As robomimic's `dataset_states_to_obs.py`: each demo's first state is restored with the xml
protocol (`reset_to(state, model_xml)`), every later state with `reset_to(state)`, and the last
next observation comes from stepping the last action. `obs[t]` is the observation of
`states[t]`, `next_obs[t]` the one after `actions[t]`; `rewards[t]` is task success in that next
state and `dones` follow the done mode. Demos run in parallel worker processes (spawned, one env
each) and are written in order to a temp file renamed into place at the end; a worker that dies
or hangs (`ExtractOptions.timeout_s` for one demo) stops the run with a `WorkerError`.

Inputs: any robomimic-layout file (obs are replaced), robosuite's raw
`collect_human_demonstrations.py` files (`data.attrs` `env` + `env_info`, demos with `states`,
`actions`, `model_file`) and robomimic's `convert_robosuite.py` output (`env_args`, no obs).
"""

from __future__ import annotations

import copy
import json
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from demolearn.data.env_metadata import check_env_name, env_metadata
from demolearn.data.hdf5_io import (
    DONE_MODES,
    DatasetWriter,
    as_text,
    compute_dones,
    list_demos,
    open_dataset,
)
from demolearn.data.validate import (
    OBS_GROUPS,
    STANDARD_DATASETS,
    Part,
    require_valid,
)
from demolearn.envs.env_args import action_dim
from demolearn.envs.object_layout import LAYOUT_FIELD, ObjectLayout, layout_of
from demolearn.envs.robosuite_setup import preload_torch_before_gl, relocate_model_xml
from demolearn.envs.workers import ordered_map
from demolearn.errors import DemolearnError
from demolearn.fileio import check_output
from demolearn.progress import progress


def parse_image_size(text: str | int) -> tuple[int, int]:
    """`84` -> (84, 84); `120x160` -> (height 120, width 160)."""
    try:
        parts = [int(p) for p in str(text).lower().split("x")]
    except ValueError:
        parts = []
    if len(parts) == 1:
        parts = parts * 2
    if len(parts) != 2 or min(parts) < 8 or max(parts) > 2048:
        raise DemolearnError(f"--image-size {text!r} is not a size", "pass a side like 84, or HxW like 120x160")
    return parts[0], parts[1]


def extraction_env_args(
    env_args: dict[str, Any],
    cameras: tuple[str, ...],
    image_hw: tuple[int, int],
    reflections: bool = False,
    layout: ObjectLayout | None = None,
) -> dict[str, Any]:
    """The source env with robomimic's data-processing settings and the requested cameras.

    Frames are rendered without table reflections unless `reflections` (see `make_env_args`).
    `object` keeps the source's layout (`envs.object_layout`) unless `layout` names another; the
    output records it explicitly, since its `env_version` becomes this robosuite's.
    """
    out_layout = layout or layout_of(env_args)
    args = copy.deepcopy(env_args)
    args["render"] = {"reflections": reflections}
    kw = args.setdefault("env_kwargs", {})
    kw.pop("env_name", None)  # convert_robosuite.py stores env_info (with env_name) as env_kwargs
    kw.update(
        has_renderer=False,
        has_offscreen_renderer=bool(cameras),
        use_camera_obs=bool(cameras),
        use_object_obs=True,
        ignore_done=True,
        reward_shaping=False,
        camera_depths=False,
    )
    kw.setdefault("control_freq", 20)
    kw.pop("renderer", None)
    kw.pop("render_camera", None)
    if cameras:
        kw["camera_names"] = list(cameras)
        kw["camera_heights"], kw["camera_widths"] = image_hw
    args["type"] = 1
    from importlib.metadata import PackageNotFoundError, version

    try:
        args["env_version"] = version("robosuite")
    except PackageNotFoundError:
        args.setdefault("env_version", "unknown")
    args[LAYOUT_FIELD] = out_layout.value
    return args


@dataclass(frozen=True)
class ExtractOptions:
    cameras: tuple[str, ...] = ()
    image_hw: tuple[int, int] = (84, 84)
    done_mode: int = 2
    workers: int = 1
    reflections: bool = False
    """Render table reflections (robosuite's default look; 2.4x slower on a CPU renderer)."""
    low_dim_extra: bool = False
    """Also store robosuite's per-object keys (e.g. `cube_pos`) besides proprio and `object`."""
    filter_key: str | None = None
    num_demos: int | None = None
    """Only the first N demos (of the filter key)."""
    layout: ObjectLayout | None = None
    """Layout of the extracted `object` (None: the source's, read from its env_args)."""
    timeout_s: float = 600.0
    """Seconds a worker may take over one demo before it counts as hung and extraction stops."""


# ---------------------------------------------------------------------------------------- worker
_ENV: Any = None
_ENV_ERROR: str | None = None


def _init_worker(env_args: dict[str, Any]) -> None:
    global _ENV, _ENV_ERROR
    try:
        from demolearn.envs.robosuite_env import RobosuiteEnv

        _ENV = RobosuiteEnv(env_args, source="env_args")
    except Exception as exc:  # noqa: BLE001 - reported by the parent as one line
        _ENV_ERROR = f"cannot build the env ({type(exc).__name__}: {exc})"


def _keys(obs: dict[str, np.ndarray], extra: bool) -> tuple[str, ...]:
    from demolearn.envs.robosuite_env import stored_obs_keys

    if extra:
        return tuple(k for k in obs if not k.endswith("proprio-state"))
    return stored_obs_keys(obs)


def replay_observations(
    env: Any, states: np.ndarray, actions: np.ndarray, model_xml: str, *, low_dim_extra: bool = False
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], np.ndarray]:
    """(obs, next_obs, success in each next state) of one demo."""
    frames = [env.reset_to(states[0], relocate_model_xml(model_xml))]
    width = len(env.get_state())
    if states.shape[1] != width:
        raise DemolearnError(
            f"states are {states.shape[1]}-wide but this env's state is {width}-wide",
            "the demo was recorded on another task, robot or robosuite version",
        )
    success = []
    n = len(states)
    for t in range(1, n + 1):
        if t < n:
            frames.append(env.reset_to(states[t]))
            success.append(env.is_success())
        else:
            obs, _, done, _ = env.step(actions[n - 1])
            frames.append(obs)
            success.append(done)
    keys = _keys(frames[0], low_dim_extra)
    stacked = {k: np.stack([fr[k] for fr in frames]) for k in keys}
    return (
        {k: v[:-1] for k, v in stacked.items()},
        {k: v[1:] for k, v in stacked.items()},
        np.asarray(success, dtype=bool),
    )


def _run(job: tuple[str, np.ndarray, np.ndarray, str, bool]) -> tuple[str, Any]:
    """(demo name, (obs, next_obs, success)) or (demo name, error line); errors never raise in a worker."""
    name, states, actions, xml, extra = job
    if _ENV_ERROR is not None:
        return name, f"{_ENV_ERROR} (fix: check --cameras and the env metadata in data.attrs['env_args'])"
    try:
        return name, replay_observations(_ENV, states, actions, xml, low_dim_extra=extra)
    except DemolearnError as exc:
        return name, str(exc)
    except Exception as exc:  # noqa: BLE001 - an unstable or incompatible replay names its demo
        return name, (
            f"replay failed ({type(exc).__name__}: {exc}) (fix: check the demo was recorded with this "
            "task and robosuite version, or leave it out with --filter-key)"
        )


def _results(
    jobs: Sequence[tuple[str, np.ndarray, np.ndarray, str, bool]],
    env_args: dict[str, Any],
    workers: int,
    timeout_s: float,
) -> Iterator[tuple[str, Any]]:
    if workers <= 1:
        if env_args.get("env_kwargs", {}).get("has_offscreen_renderer"):
            preload_torch_before_gl()
        _init_worker(env_args)
        for job in jobs:
            yield _run(job)
        return
    yield from ordered_map(
        _run,
        jobs,
        workers=workers,
        start_method="spawn",
        initializer=_init_worker,
        initargs=(env_args,),
        timeout_s=timeout_s,
        name="extraction",
        label=lambda job: f"replaying {job[0]}",
    )


# ---------------------------------------------------------------------------------------- parent
def read_replay_source(f: Any, path: Path, names: list[str]) -> dict[str, Any]:
    """Env metadata (checked) for replaying demos of an open file, or a clear error."""
    env_args = env_metadata(f)
    if env_args is None:
        raise DemolearnError(
            "has no env metadata (data.attrs 'env_args', or 'env' + 'env_info')",
            "replaying needs the robosuite env: add env_args, or regenerate the dataset",
            path=path,
            key="data/env_args",
        )
    if env_args.get("type", 1) != 1:
        raise DemolearnError(
            f"env type {env_args.get('type')} is not a robosuite env",
            "only robosuite datasets can be replayed",
            path=path,
            key="data/env_args/type",
        )
    check_env_name(env_args, path)
    want = action_dim(env_args)
    for name in names:
        demo = f["data"][name]
        where = f"data/{name}"
        for key in ("states", "actions"):
            if key not in demo:
                raise DemolearnError(
                    "is missing",
                    "replaying needs per-step states and actions: regenerate the demo",
                    path=path,
                    key=f"{where}/{key}",
                )
        s, a = demo["states"].shape, demo["actions"].shape
        if len(s) != 2 or len(a) != 2 or s[0] != a[0] or s[0] == 0:
            raise DemolearnError(
                f"states {s} and actions {a} do not have the same number of (T > 0) steps",
                "regenerate the demo",
                path=path,
                key=f"{where}/states",
            )
        if want is not None and a[1] != want:
            raise DemolearnError(
                f"actions are {a[1]}-dim but the env '{env_args['env_name']}' takes {want}",
                "use a dataset recorded on this task, or fix data.attrs['env_args']",
                path=path,
                key=f"{where}/actions",
            )
        if "model_file" not in demo.attrs:
            raise DemolearnError(
                "demo has no model_file attribute: its scene cannot be restored",
                "regenerate the demo (the xml protocol needs the recorded MuJoCo model)",
                path=path,
                key=f"{where}/model_file",
            )
        for key in ("states", "actions"):
            arr = demo[key][()]
            if not np.isfinite(arr).all():
                raise DemolearnError("contains NaN or inf", "regenerate this demo", path=path, key=f"{where}/{key}")
    return env_args


def extract_obs(
    src: str | Path,
    out: str | Path,
    options: ExtractOptions = ExtractOptions(),
    *,
    force: bool = False,
    show_progress: bool = True,
) -> dict[str, Any]:
    """Write `out`: the demos of `src` with observations regenerated by replaying their states."""
    src, out = Path(src), Path(out)
    if options.done_mode not in DONE_MODES:
        raise DemolearnError(f"--done-mode {options.done_mode}", "use 0 (success), 1 (end) or 2 (either)")
    if options.workers < 1:
        raise DemolearnError(f"--workers {options.workers}", "use at least 1 worker")
    if src.exists() and out.exists() and src.resolve() == out.resolve():
        raise DemolearnError("the output is the input", "write the extracted dataset to a new file", path=out)
    check_output(out, force=force)
    require_valid(src, part=Part.REPLAY)  # its obs, rewards and dones are replaced: they are not checked
    names, env_args, data_attrs, masks = _read_source(src, options)
    data_attrs["extracted_from"] = str(src)
    data_attrs["done_mode"] = options.done_mode
    renamed = _write_extracted(src, out, names, env_args, data_attrs, masks, options, show_progress)
    first = next(iter(renamed.values()))
    with open_dataset(out) as f:
        keys = {k: list(f["data"][first]["obs"][k].shape[1:]) for k in f["data"][first]["obs"]}
    return {
        "path": out,
        "num_demos": len(renamed),
        "obs": keys,
        "filter_keys": sorted(k for k, v in masks.items() if v),
        "env_args": json.loads(json.dumps(env_args)),
    }


def _read_source(
    src: Path, options: ExtractOptions
) -> tuple[list[str], dict[str, Any], dict[str, Any], dict[str, list[str]]]:
    """(demo names, extraction env_args, data attrs, filter keys over those demos) of the source."""
    with open_dataset(src) as f:
        names = list_demos(f, options.filter_key)
        if options.num_demos is not None:
            if options.num_demos < 1:
                raise DemolearnError(f"--demos {options.num_demos}", "ask for at least 1 demo")
            names = names[: options.num_demos]
        env_args = extraction_env_args(
            read_replay_source(f, src, names), options.cameras, options.image_hw, options.reflections, options.layout
        )
        data_attrs = {k: v for k, v in f["data"].attrs.items() if k not in ("env_args", "env_info", "env", "total")}
        masks = {}
        if "mask" in f:
            chosen = set(names)
            for key in f["mask"]:
                masks[key] = [n for n in (as_text(v) for v in f["mask"][key][()]) if n in chosen]
    return names, env_args, data_attrs, masks


def _write_extracted(
    src: Path,
    out: Path,
    names: list[str],
    env_args: dict[str, Any],
    data_attrs: dict[str, Any],
    masks: dict[str, list[str]],
    options: ExtractOptions,
    show_progress: bool,
) -> dict[str, str]:
    """Replay the demos and write them (and the filter keys left) to `out`; source name -> new name."""
    renamed: dict[str, str] = {}
    with (
        DatasetWriter(out, env_args, attrs=data_attrs) as writer,  # aborts on any exception
        progress(total=len(names), desc="extract-obs", enabled=show_progress) as bar,
    ):
        with open_dataset(src) as f:
            jobs = [
                (
                    n,
                    f["data"][n]["states"][()],
                    f["data"][n]["actions"][()],
                    as_text(f["data"][n].attrs["model_file"]),
                    options.low_dim_extra,
                )
                for n in names
            ]
            for name, result in _results(jobs, env_args, min(options.workers, len(names)), options.timeout_s):
                if isinstance(result, str):
                    raise DemolearnError(result, path=src, key=f"data/{name}")
                renamed[name] = _add_replayed(writer, f, name, result, options.done_mode)
                bar.update(1)
        for key, members in masks.items():
            if members:  # a key whose demos were all left out (--demos, --filter-key) is dropped
                writer.set_mask(key, [renamed[n] for n in members])
        writer.commit()
    return renamed


def _add_replayed(writer: DatasetWriter, f: Any, name: str, result: Any, done_mode: int) -> str:
    """Add source demo `name` of the open file `f` with its replayed (obs, next_obs, success); its new name."""
    obs, next_obs, success = result
    demo = f["data"][name]
    attrs = {k: v for k, v in demo.attrs.items() if k not in ("num_samples", "model_file")}
    attrs["source_demo"] = name
    extra = {
        k: demo[k][()] for k in demo if k not in STANDARD_DATASETS and k not in OBS_GROUPS and hasattr(demo[k], "shape")
    }
    return writer.add(
        actions=demo["actions"][()],
        states=demo["states"][()],
        obs=obs,
        next_obs=next_obs,
        rewards=success.astype(np.float64),
        dones=compute_dones(success, done_mode),
        model_xml=as_text(demo.attrs["model_file"]),
        attrs=attrs,
        extra=extra,
    )
