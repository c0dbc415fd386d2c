"""Fuzzing the dataset readers: a valid file, one defect at a time, every command that reads it.

The base file is made once by the real generator (3 scripted Lift demos, plus a small gzip'd
`agentview_image` per demo so image defects have something to break) and is one the real
loader trains on. Each defect kind in `DEFECTS` mutates a copy, with the demo, key, step and
value drawn by hypothesis, and the copy is fed to `dataset info`, `dataset validate`, `train`
(1 step of BC), `dataset extract-obs` and `dataset merge` through `demolearn.cli.main`.

A rejection must be exit status 2, one line on stderr (`validate` prints one line per problem:
all must be well-formed) starting `demolearn: error: ` and naming the file and, where the
defect has one, the demo and key; the input's bytes are unchanged and no output or temp file is
left. No exception may escape. A command in a kind's `accepted_by` must instead succeed: each
such acceptance is a decision, written next to it with its reason.

`test_sample_through_subprocesses` runs a sample of kinds through real `python -m demolearn.cli`
processes, where a traceback or a stray warning would show on the real stderr.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import subprocess
import sys
from collections.abc import Callable
from contextlib import redirect_stderr, redirect_stdout
from dataclasses import dataclass
from enum import Enum
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from demolearn.cli import main
from demolearn.data.validate import Part, require_valid


class Cmd(str, Enum):
    INFO = "info"
    VALIDATE = "validate"
    TRAIN = "train"
    EXTRACT = "extract-obs"
    MERGE = "merge"


NONE: frozenset[Cmd] = frozenset()
REPLAY_OK = frozenset({Cmd.EXTRACT})
"""extract-obs regenerates obs, rewards and dones by replaying states: defects there are what it repairs."""
DEMOS = ("demo_0", "demo_1", "demo_2")
OBS_KEYS = ("object", "robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "robot0_joint_pos")


@dataclass
class Ctx:
    """What a mutation gets: the copy to break, a folder for helper files, and hypothesis' draw."""

    path: Path
    scratch: Path
    draw: Callable[..., object]

    def demo(self) -> str:
        return str(self.draw(st.sampled_from(DEMOS)))

    def obs(self) -> tuple[str, str]:
        return str(self.draw(st.sampled_from(("obs", "next_obs")))), str(self.draw(st.sampled_from(OBS_KEYS)))

    def step(self, n: int) -> int:
        return int(self.draw(st.integers(0, n - 1)))

    def h5(self) -> h5py.File:
        return h5py.File(self.path, "a")


Mutation = Callable[[Ctx], "str | None"]
"""Breaks the file; returns the key the error must name (None: a whole-file defect)."""


@dataclass(frozen=True)
class Defect:
    name: str
    mutate: Mutation
    accepted_by: frozenset[Cmd] = NONE
    why: str = ""
    """Why the commands in `accepted_by` accept it."""


def _replace(f: h5py.File, key: str, value: object) -> None:
    del f[key]
    f[key] = value


def _poke(value: float, group: str | None = None) -> Mutation:
    """One entry of a float dataset set to `value` (NaN, inf, 1e300)."""

    def mutate(c: Ctx) -> str:
        demo = c.demo()
        if group == "obs":
            g, k = c.obs()
            key = f"data/{demo}/{g}/{k}"
        else:
            key = f"data/{demo}/{group}"
        with c.h5() as f:
            a = f[key][()].astype(np.float64)
            flat = a.reshape(len(a), -1)
            flat[c.step(len(a)), int(c.draw(st.integers(0, flat.shape[1] - 1)))] = value
            _replace(f, key, flat.reshape(a.shape))
        return key

    return mutate


def _resize(name: str, delta: int) -> Mutation:
    """A per-step dataset one step shorter (or longer) than actions."""

    def mutate(c: Ctx) -> str:
        demo = c.demo()
        key = f"data/{demo}/{name}" if "/" not in name else f"data/{demo}/{name.replace('*', c.obs()[1])}"
        with c.h5() as f:
            a = f[key][()]
            _replace(f, key, a[:delta] if delta < 0 else np.concatenate([a, a[:delta]]))
        return key

    return mutate


def _set_dataset(name: str, make: Callable[[np.ndarray], np.ndarray]) -> Mutation:
    def mutate(c: Ctx) -> str:
        demo = c.demo()
        if name == "obs":
            g, k = c.obs()
            key = f"data/{demo}/{g}/{k}"
        elif name == "image":
            key = f"data/{demo}/{c.obs()[0]}/agentview_image"
        else:
            key = f"data/{demo}/{name}"
        with c.h5() as f:
            _replace(f, key, make(f[key][()]))
        return key

    return mutate


def _delete(where: Callable[[Ctx], str]) -> Mutation:
    def mutate(c: Ctx) -> str:
        key = where(c)
        with c.h5() as f:
            del f[key]
        return key

    return mutate


def _set_attr(where: str, name: str, value: Callable[[Ctx], object], key: str = "{obj}/{name}") -> Mutation:
    def mutate(c: Ctx) -> str:
        obj = where.replace("DEMO", c.demo())
        with c.h5() as f:
            f[obj].attrs[name] = value(c)
        return key.format(obj=obj, name=name)

    return mutate


def _env_args(edit: Callable[[dict], object], key: str = "data/env_args") -> Mutation:
    def mutate(c: Ctx) -> str:
        with c.h5() as f:
            args = json.loads(f["data"].attrs["env_args"])
            new = edit(args)
            f["data"].attrs["env_args"] = new if isinstance(new, str) else json.dumps(new)
        return key

    return mutate


def _helper_file(c: Ctx, shape: tuple[int, ...]) -> Path:
    other = c.scratch / "elsewhere.hdf5"
    with h5py.File(other, "w") as g:
        g["x"] = np.zeros(shape)
    return other


def _external_link(c: Ctx) -> str:
    demo = c.demo()
    target = c.draw(st.sampled_from(("obs", "actions", "demo", "mask")))
    with c.h5() as f:
        if target == "demo":
            key = f"data/{demo}"
        elif target == "mask":
            key = "mask/valid"
        elif target == "actions":
            key = f"data/{demo}/actions"
        else:
            g, k = c.obs()
            key = f"data/{demo}/{g}/{k}"
        other = _helper_file(c, f[key].shape if isinstance(f[key], h5py.Dataset) else (1,))
        del f[key]
        f[key] = h5py.ExternalLink(str(other), "/x")
    return key


def _soft_link(c: Ctx) -> str:
    demo = c.demo()
    g, k = c.obs()
    key = f"data/{demo}/{g}/{k}"
    with c.h5() as f:
        del f[key]
        f[key] = h5py.SoftLink(f"/data/{demo}/{g}/object" if k != "object" else f"/data/{demo}/{g}/robot0_eef_pos")
    return key


def _external_storage(c: Ctx) -> str:
    demo = c.demo()
    key = f"data/{demo}/{c.draw(st.sampled_from(('actions', 'rewards', 'states')))}"
    with c.h5() as f:
        a = f[key][()]
        raw = c.scratch / "raw.bin"
        raw.write_bytes(a.astype("<f8").tobytes())
        del f[key]
        f.create_dataset(key, shape=a.shape, dtype="<f8", external=[(str(raw), 0, a.size * 8)])
    return key


def _virtual(c: Ctx) -> str:
    demo = c.demo()
    key = f"data/{demo}/actions"
    with c.h5() as f:
        shape = f[key].shape
        other = _helper_file(c, shape)
        layout = h5py.VirtualLayout(shape=shape, dtype="f8")
        layout[...] = h5py.VirtualSource(str(other), "x", shape=shape)
        del f[key]
        f.create_virtual_dataset(key, layout)
    return key


def _huge_declared(c: Ctx) -> str:
    """actions declared (10^9, 7) with only its first rows written: reading it would take 56 GB."""
    demo = c.demo()
    key = f"data/{demo}/actions"
    with c.h5() as f:
        a = f[key][()]
        del f[key]
        ds = f.create_dataset(key, shape=(10**9, a.shape[1]), dtype="f8", chunks=(64, a.shape[1]))
        ds[: len(a)] = a
    return key


def _truncate(c: Ctx) -> None:
    raw = c.path.read_bytes()
    cut = int(len(raw) * float(c.draw(st.floats(0.02, 0.98))))
    c.path.write_bytes(raw[:cut])


def _garbage(c: Ctx) -> None:
    head = b"\x89HDF\r\n\x1a\n" if c.draw(st.booleans()) else b""
    c.path.write_bytes(head + bytes(c.draw(st.binary(min_size=0, max_size=2048))))


def _corrupt_chunk(c: Ctx) -> str:
    demo = c.demo()
    key = f"data/{demo}/obs/agentview_image"
    with h5py.File(c.path) as f:
        ds = f[key]
        info = ds.id.get_chunk_info(c.step(ds.id.get_num_chunks()))
    raw = bytearray(c.path.read_bytes())
    raw[info.byte_offset : info.byte_offset + info.size] = bytes(info.size)
    c.path.write_bytes(bytes(raw))
    return key


def _empty_demo(c: Ctx) -> str:
    demo = c.demo()
    with c.h5() as f:
        demo_path = f"data/{demo}"
        names: list[str] = []
        f[demo_path].visititems(lambda n, o: names.append(n) if isinstance(o, h5py.Dataset) else None)
        for n in names:
            _replace(f[demo_path], n, f[demo_path][n][()][:0])
        f[demo_path].attrs["num_samples"] = 0
    return f"data/{demo}/actions"


def _drop_obs_key_later(c: Ctx) -> str:
    demo = str(c.draw(st.sampled_from(DEMOS[1:])))  # the first demo sets the schema
    g, k = c.obs()
    key = f"data/{demo}/{g}/{k}"
    with c.h5() as f:
        del f[key]
    return key


def _extra_obs_key_later(c: Ctx) -> str:
    demo = str(c.draw(st.sampled_from(DEMOS[1:])))
    g = c.obs()[0]
    key = f"data/{demo}/{g}/surprise"
    with c.h5() as f:
        f[key] = np.zeros((f[f"data/{demo}/actions"].shape[0], 2))
    return key


def _obs_group_array(c: Ctx) -> str:
    demo = c.demo()
    g = c.obs()[0]
    key = f"data/{demo}/{g}"
    with c.h5() as f:
        _replace(f, key, np.zeros((3, 3)))
    return key


def _demo_is_array(c: Ctx) -> str:
    demo = c.demo()
    with c.h5() as f:
        _replace(f, f"data/{demo}", np.zeros(4))
    return f"data/{demo}"


def _data_is_array(c: Ctx) -> str:
    with c.h5() as f:
        del f["data"]
        f["data"] = np.zeros(3)
    return "data"


def _mask_is_array(c: Ctx) -> str:
    with c.h5() as f:
        del f["mask"]
        f["mask"] = np.array([b"demo_0"])
    return "mask"


def _extra_group(c: Ctx) -> str:
    with c.h5() as f:
        f.create_group("data/notes").attrs["text"] = "not a demo"
    return "data/notes/actions"


def _extra_attrs(c: Ctx) -> None:
    where = c.draw(st.sampled_from(("data", "data/demo_1", "data/demo_2/obs", "mask")))
    with c.h5() as f:
        f[where].attrs[str(c.draw(st.sampled_from(("comment", "annotator", "x"))))] = c.draw(
            st.one_of(st.integers(-5, 5), st.text(max_size=8), st.floats(allow_nan=False, allow_infinity=False))
        )


def _extra_dataset(c: Ctx) -> None:
    with c.h5() as f:
        f[f"data/{c.demo()}/annotations"] = np.arange(5)


def _int_actions(c: Ctx) -> None:
    with c.h5() as f:
        for d in DEMOS:
            _replace(f, f"data/{d}/actions", np.round(f[f"data/{d}/actions"][()]).astype(np.int32))


def _no_demos(c: Ctx) -> str:
    with c.h5() as f:
        for d in DEMOS:
            del f[f"data/{d}"]
    return "data"


def _del_attr(c: Ctx, name: str) -> str:
    demo = "demo_0"
    with c.h5() as f:
        del f[f"data/{demo}"].attrs[name]
    return f"data/{demo}/{name}"


def _del_data_attr(c: Ctx, name: str) -> None:
    with c.h5() as f:
        del f["data"].attrs[name]


def _group_at(c: Ctx, key: str) -> None:
    with c.h5() as f:
        del f[key]
        f.create_group(key)


def _set_dataset_at(key: str, value: Callable[[Ctx], np.ndarray]) -> Mutation:
    def mutate(c: Ctx) -> str:
        with c.h5() as f:
            _replace(f, key, value(c))
        return key

    return mutate


def _no_data_group(c: Ctx) -> str:
    with c.h5() as f:
        f.move("data", "stuff")
    return "data"


DEFECTS: tuple[Defect, ...] = (
    # ------------------------------------------------------------------ the file as a whole
    Defect("truncated", _truncate),
    Defect("not_hdf5", _garbage),
    Defect("no_data_group", _no_data_group),
    Defect("data_is_array", _data_is_array),
    Defect("no_demos", _no_demos),
    Defect("extra_group_in_data", _extra_group),
    # ------------------------------------------------------------------ links and storage outside the file
    Defect("external_link", _external_link),
    Defect("soft_link", _soft_link),
    Defect("external_storage", _external_storage),
    Defect("virtual_dataset", _virtual),
    # ------------------------------------------------------------------ declared sizes
    Defect("huge_declared_dataset", _huge_declared),
    Defect(
        "num_samples_lies",
        _set_attr("data/DEMO", "num_samples", lambda c: int(c.draw(st.sampled_from((0, 47, 49, 10**12))))),
    ),
    Defect("num_samples_not_int", _set_attr("data/DEMO", "num_samples", lambda c: "forty-eight", key="{obj}")),
    Defect("total_lies", _set_attr("data", "total", lambda c: int(c.draw(st.integers(10**6, 10**15))))),
    Defect("total_not_int", _set_attr("data", "total", lambda c: 3.5)),
    # ------------------------------------------------------------------ demo groups
    Defect("demo_is_array", _demo_is_array),
    Defect("empty_demo", _empty_demo),
    Defect("missing_actions", _delete(lambda c: f"data/{c.demo()}/actions")),
    Defect("actions_1d", _set_dataset("actions", lambda a: a[:, 0])),
    Defect("actions_wrong_width", _set_dataset("actions", lambda a: np.concatenate([a, a], axis=1))),
    Defect("actions_nan", _poke(np.nan, "actions")),
    Defect("actions_inf", _poke(-np.inf, "actions")),
    Defect("actions_beyond_float32", _poke(3e39, "actions")),
    Defect("actions_strings", _set_dataset("actions", lambda a: np.full(a.shape, b"x"))),
    Defect(
        "actions_int", _int_actions, frozenset(Cmd), "integer actions are numbers: every reader casts them to float"
    ),
    Defect("states_short", _resize("states", -1)),
    Defect("states_nan", _poke(np.nan, "states")),
    Defect(
        "states_missing",
        _delete(lambda c: "data/demo_0/states"),
        frozenset(Cmd) - REPLAY_OK,
        "states are optional for training and inspection (robomimic's real-robot files have none); "
        "only a replay needs them",
    ),
    Defect(
        "model_file_missing",
        lambda c: _del_attr(c, "model_file"),
        frozenset(Cmd) - REPLAY_OK,
        "the MuJoCo model is read only to replay a demo",
    ),
    # (both in demo_0, the demo `extract-obs --demos 1` replays: a demo it leaves out may lack them)
    # ------------------------------------------------------------------ rewards and dones
    Defect("rewards_nan", _poke(np.nan, "rewards"), REPLAY_OK),
    Defect("rewards_short", _resize("rewards", -1), REPLAY_OK),
    Defect("rewards_beyond_float32", _poke(1e300, "rewards"), REPLAY_OK),
    Defect("dones_long", _resize("dones", 1), REPLAY_OK),
    Defect("dones_not_binary", _set_dataset("dones", lambda a: a * 2 + 1), REPLAY_OK),
    # ------------------------------------------------------------------ observations
    Defect("obs_nan", _poke(np.nan, "obs"), REPLAY_OK),
    Defect("obs_inf", _poke(np.inf, "obs"), REPLAY_OK),
    Defect("obs_beyond_float32", _poke(-1e300, "obs"), REPLAY_OK),
    Defect("obs_short", _resize("obs/*", -1), REPLAY_OK),
    Defect("obs_strings", _set_dataset("obs", lambda a: np.full(a.shape[:1], b"nope")), REPLAY_OK),
    Defect("obs_scalar", _set_dataset("obs", lambda a: np.float64(1.0)), REPLAY_OK),
    Defect("obs_key_missing_in_later_demo", _drop_obs_key_later, REPLAY_OK),
    Defect("obs_key_extra_in_later_demo", _extra_obs_key_later, REPLAY_OK),
    Defect("obs_group_is_array", _obs_group_array, REPLAY_OK),
    Defect("image_float", _set_dataset("image", lambda a: a.astype(np.float32)), REPLAY_OK),
    Defect("image_chw", _set_dataset("image", lambda a: np.ascontiguousarray(a.transpose(0, 3, 1, 2))), REPLAY_OK),
    Defect(
        "image_corrupt_chunk",
        _corrupt_chunk,
        frozenset({Cmd.TRAIN, Cmd.EXTRACT}),
        "train checks images by shape and dtype and decompresses only the keys it trains on (here low-dim "
        "only); extract-obs replaces the images",
    ),
    # ------------------------------------------------------------------ filter keys
    Defect("mask_names_missing_demo", _set_dataset_at("mask/valid", lambda c: np.array([b"demo_7"]))),
    Defect("mask_numeric", _set_dataset_at("mask/train", lambda c: np.arange(2))),
    Defect("mask_key_is_group", lambda c: (_group_at(c, "mask/valid"), "mask/valid")[1]),
    Defect("mask_is_array", _mask_is_array),
    Defect(
        "train_key_missing",
        _delete(lambda c: "mask/train"),
        frozenset(Cmd) - {Cmd.TRAIN},
        "a file without a train key is valid; training on all of it would train on the validation demos",
    ),
    Defect(
        "no_filter_keys",
        _delete(lambda c: "mask"),
        frozenset(Cmd),
        "robomimic trains on every demo of a file without filter keys (and computes no validation loss)",
    ),
    # ------------------------------------------------------------------ env metadata
    Defect("env_args_not_json", _env_args(lambda a: "{'env_name': 'Lift'")),
    Defect("env_args_not_object", _env_args(lambda a: [a])),
    Defect("env_kwargs_not_object", _env_args(lambda a: {**a, "env_kwargs": [1, 2]}, "data/env_args/env_kwargs")),
    Defect("env_name_not_string", _env_args(lambda a: {**a, "env_name": ["Lift"]}, "data/env_args/env_name")),
    Defect(
        "robots_not_names",
        _env_args(lambda a: {**a, "env_kwargs": {**a["env_kwargs"], "robots": [7]}}, "data/env_args/env_kwargs/robots"),
    ),
    Defect("env_name_unknown", _env_args(lambda a: {**a, "env_name": "StackNine"}, "data/env_args/env_name")),
    Defect(
        "env_args_missing",
        lambda c: (_del_data_attr(c, "env_args"), None)[1],
        frozenset({Cmd.INFO, Cmd.VALIDATE, Cmd.TRAIN}),
        "real-robot files have no env metadata: they can be inspected and trained on (without rollouts), "
        "but not replayed, nor merged with a file that has it",
    ),
    # ------------------------------------------------------------------ harmless extras
    Defect("extra_attrs", _extra_attrs, frozenset(Cmd), "unknown attributes are metadata nobody reads"),
    Defect(
        "extra_dataset_in_demo",
        _extra_dataset,
        frozenset(Cmd),
        "per-demo extras are kept (merge and extract-obs copy them) and not read",
    ),
)


def test_defect_table_is_large_and_distinct() -> None:
    names = [d.name for d in DEFECTS]
    assert len(names) == len(set(names)) and len(names) >= 30, len(names)
    assert all(d.why or d.accepted_by == REPLAY_OK for d in DEFECTS if d.accepted_by), "every acceptance says why"


# ---------------------------------------------------------------------------------------- running
EXAMPLES = int(os.environ.get("DEMOLEARN_FUZZ_EXAMPLES", "2"))
"""Hypothesis examples per defect kind (derandomized: CI sees the same ones every time)."""
_ACCEPTED_RUNS: set[tuple[str, Cmd]] = set()
"""(kind, command) pairs whose acceptance already ran: a training step or a replay per kind suffices."""
REPLAYED = {
    "rewards_nan",
    "obs_nan",
    "obs_group_is_array",
    "image_corrupt_chunk",
    "no_filter_keys",
    "extra_attrs",
    "extra_dataset_in_demo",
    "actions_int",
    "train_key_missing",
}
"""Kinds whose acceptance by extract-obs runs the real replay (an env per call: the slow part of the suite).

For the other kinds extract-obs accepts, every one a defect in obs / rewards / dones that a replay
never reads, the test checks what decides it: the validator's `Part.REPLAY` scan accepts the
file. `DEMOLEARN_FUZZ_FULL=1` replays them all."""
FULL = os.environ.get("DEMOLEARN_FUZZ_FULL") == "1"


def _sha(path: Path) -> str | None:
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else None


@pytest.fixture(scope="module")
def base(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """3 generated Lift demos with an 8x8 gzip'd `agentview_image`; the real loader accepts it."""
    from demolearn.data.arrays import load_demo_arrays
    from demolearn.demos.cli import build_dataset

    path = tmp_path_factory.mktemp("fuzz") / "base.hdf5"
    build_dataset(task="lift", recipe="ph", num_demos=3, out=path, seed=0, workers=1, show_progress=False)
    rng = np.random.default_rng(0)
    with h5py.File(path, "a") as f:
        for d in DEMOS:
            n = f[f"data/{d}/actions"].shape[0]
            for g in ("obs", "next_obs"):
                f[f"data/{d}/{g}"].create_dataset(
                    "agentview_image",
                    data=rng.integers(0, 255, (n, 8, 8, 3), np.uint8),
                    chunks=(1, 8, 8, 3),
                    compression="gzip",
                    compression_opts=1,
                )
    arrays = load_demo_arrays(path, [*OBS_KEYS, "agentview_image"], filter_key="train", next_obs=True)
    assert arrays.num_samples > 0
    os.chmod(path, 0o444)
    return path


def _argv(cmd: Cmd, path: Path, base: Path, work: Path) -> tuple[list[str], Path | None]:
    """The command line and the output it would write."""
    if cmd is Cmd.INFO:
        return ["dataset", "info", str(path), "--quiet"], None
    if cmd is Cmd.VALIDATE:
        return ["dataset", "validate", str(path), "--quiet"], None
    if cmd is Cmd.TRAIN:
        out = work / "run"
        return [
            "train",
            "--algo",
            "bc",
            "--dataset",
            str(path),
            "--out",
            str(out),
            "--quiet",
            "--set",
            "train.num_epochs=1",
            "--set",
            "train.steps_per_epoch=1",
            "--set",
            "train.batch_size=8",
            "--set",
            "train.valid_batches=1",
            "--set",
            "train.num_threads=1",
            "--set",
            "eval.every_epochs=0",
        ], out
    if cmd is Cmd.EXTRACT:
        out = work / "extracted.hdf5"
        return ["dataset", "extract-obs", str(path), str(out), "--demos", "1", "--quiet"], out
    out = work / "merged.hdf5"
    return ["dataset", "merge", str(out), str(base), str(path), "--quiet"], out


def _in_process(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse
            code = int(exc.code or 0)
    return code, out.getvalue(), err.getvalue()


def _subprocess(argv: list[str]) -> tuple[int, str, str]:
    root = Path(__file__).resolve().parents[2]
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")]),
        "DEMOLEARN_NO_PROGRESS": "1",
    }
    p = subprocess.run(
        [sys.executable, "-m", "demolearn.cli", *argv],
        capture_output=True,
        text=True,
        env=env,
        check=False,
        timeout=600,
    )
    return p.returncode, p.stdout, p.stderr


def _check(
    defect: Defect,
    cmd: Cmd,
    path: Path,
    key: str | None,
    base: Path,
    work: Path,
    run: Callable[[list[str]], tuple[int, str, str]],
) -> None:
    argv, out = _argv(cmd, path, base, work)
    before, base_before = _sha(path), _sha(base)
    code, stdout, stderr = run(argv)
    what = f"{defect.name} / {cmd.value}: exit {code}\nstderr: {stderr[-2000:]}"
    assert "Traceback" not in stdout + stderr, what
    if cmd in defect.accepted_by:
        assert code == 0, what
        assert out is None or out.exists(), what
    else:
        assert code == 2, what
        lines = stderr.strip().splitlines()
        if cmd is not Cmd.VALIDATE:  # validate lists every problem, one line each
            assert 1 <= len(lines) <= 2, what
        else:
            assert lines, what
        for line in lines if cmd is Cmd.VALIDATE else lines[-1:]:
            assert line.startswith(f"demolearn: error: {path}"), what
            assert "(fix: " in line, what
        if key is not None:  # validate: the first problem is the defect, later ones may follow from it
            assert f"key '{key}" in (lines[0] if cmd is Cmd.VALIDATE else lines[-1]), f"{what}\nexpected '{key}'"
        assert out is None or not out.exists(), f"{what}\nan output was left: {out}"
    assert _sha(path) == before and _sha(base) == base_before, f"{what}\nan input was modified"
    assert not list(work.glob(".*.tmp-*")), f"{what}\na temp file was left"
    if out is not None and out.exists():
        shutil.rmtree(out) if out.is_dir() else out.unlink()


def _mutated(base: Path, work: Path, defect: Defect, draw: Callable[..., object]) -> tuple[Path, str | None]:
    path = work / f"{defect.name}.hdf5"
    shutil.copyfile(base, path)
    os.chmod(path, 0o644)
    scratch = work / "scratch"
    scratch.mkdir(exist_ok=True)
    key = defect.mutate(Ctx(path, scratch, draw))
    return path, key


@pytest.mark.parametrize("defect", DEFECTS, ids=[d.name for d in DEFECTS])
def test_defect_on_every_command(defect: Defect, base: Path, tmp_path: Path) -> None:
    counter = iter(range(10**6))

    @settings(
        max_examples=EXAMPLES, derandomize=True, database=None, deadline=None, suppress_health_check=list(HealthCheck)
    )
    @given(data=st.data())
    def run(data: st.DataObject) -> None:
        work = tmp_path / f"ex{next(counter)}"
        work.mkdir()
        path, key = _mutated(base, work, defect, data.draw)
        for cmd in Cmd:
            costly = cmd in defect.accepted_by and cmd in (Cmd.TRAIN, Cmd.EXTRACT)
            if costly and (defect.name, cmd) in _ACCEPTED_RUNS:
                continue
            if costly and cmd is Cmd.EXTRACT and not FULL and defect.name not in REPLAYED:
                before = _sha(path)
                require_valid(path, part=Part.REPLAY)
                assert _sha(path) == before
                continue
            _check(defect, cmd, path, key, base, work, _in_process)
            if costly:
                _ACCEPTED_RUNS.add((defect.name, cmd))

    run()


SUBPROCESS_SAMPLE = (
    "external_link",
    "truncated",
    "actions_nan",
    "env_args_not_json",
    "huge_declared_dataset",
    "obs_nan",
)
"""Kinds also run through real processes: `info`, `validate` and `merge` each; train and extract-obs on two."""


@pytest.mark.parametrize("name", SUBPROCESS_SAMPLE)
def test_sample_through_subprocesses(name: str, base: Path, tmp_path: Path) -> None:
    defect = next(d for d in DEFECTS if d.name == name)
    heavy = name in ("external_link", "obs_nan")

    @settings(max_examples=1, derandomize=True, database=None, deadline=None, suppress_health_check=list(HealthCheck))
    @given(data=st.data())
    def run(data: st.DataObject) -> None:
        work = tmp_path / "ex"
        work.mkdir(exist_ok=True)
        path, key = _mutated(base, work, defect, data.draw)
        for cmd in (Cmd.INFO, Cmd.VALIDATE, Cmd.MERGE, *((Cmd.TRAIN, Cmd.EXTRACT) if heavy else ())):
            _check(defect, cmd, path, key, base, work, _subprocess)

    run()
