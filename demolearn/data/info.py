"""`dataset info`: summarize a dataset after the validator's full scan (`data.validate`).

The summary: demos, samples, observation keys, action ranges, filter keys, and trajectory
lengths per filter key, operator tier and operator.
"""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from demolearn.data.validate import as_text, scan
from demolearn.envs.object_layout import LAYOUT_FIELD, layout_of


def _length_stats(lengths: list[int]) -> dict[str, float]:
    a = np.asarray(lengths, dtype=np.float64)
    if not len(a):
        return {"count": 0, "mean": 0.0, "std": 0.0, "min": 0, "max": 0}
    return {"count": len(a), "mean": float(a.mean()), "std": float(a.std()), "min": int(a.min()), "max": int(a.max())}


def dataset_info(path: str | Path, *, full: bool = True, show_progress: bool = False) -> dict[str, Any]:
    """The summary `demolearn dataset info` prints; raises the first problem the scan found."""
    sc = scan(path, full=full, show_progress=show_progress)
    if sc.problems:
        raise sc.problems[0]
    lengths = {d.name: d.length for d in sc.demos}
    by_tier: dict[str, list[int]] = defaultdict(list)
    by_op: dict[str, list[int]] = defaultdict(list)
    for d in sc.demos:
        if d.tier is not None:
            by_tier[d.tier].append(d.length)
        if d.operator is not None:
            by_op[d.operator].append(d.length)
    by_skill: dict[str, list[bool]] = defaultdict(list)
    for d in sc.demos:
        if d.skill is not None and d.success is not None:
            by_skill[f"{d.skill:g}"].append(d.success)
    rewarded = [d.success for d in sc.demos if d.success is not None]
    env = sc.env_args or {}
    generation: dict[str, Any] = {}
    # written by `demolearn generate`: the demonstrators' success (MG keeps every rollout, so there
    # success is reported per skill instead)
    if "generation_stats" in sc.attrs and not by_skill:
        try:
            generation = {
                op: {**v, "success_rate": v["kept"] / v["attempts"] if v["attempts"] else None}
                for op, v in json.loads(as_text(sc.attrs["generation_stats"])).items()
            }
        except (json.JSONDecodeError, KeyError, TypeError, AttributeError):
            generation = {}
    return {
        "path": str(sc.path),
        "env_name": env.get("env_name"),
        "env_version": env.get("env_version"),
        "object_layout": layout_of(env, path=sc.path).value if env else None,
        "object_layout_from": (LAYOUT_FIELD if LAYOUT_FIELD in env else "env_version") if env else None,
        "action_dim": None if sc.action_min is None else int(sc.action_min.shape[0]),
        "num_demos": len(sc.demos),
        "num_samples": int(sum(lengths.values())),
        "has_obs": not sc.raw,
        "obs": {k: {"shape": list(s), "dtype": dt} for k, (s, dt) in sc.obs.items()},
        "has_next_obs": sc.has_next_obs,
        "actions": {
            "min": [] if sc.action_min is None else sc.action_min.tolist(),
            "max": [] if sc.action_max is None else sc.action_max.tolist(),
        },
        "filter_keys": {k: len(v) for k, v in sorted(sc.masks.items())},
        "length": {
            "all": _length_stats(list(lengths.values())),
            "by_filter_key": {k: _length_stats([lengths[n] for n in v]) for k, v in sorted(sc.masks.items())},
            "by_tier": {k: _length_stats(v) for k, v in sorted(by_tier.items())},
            "by_operator": {k: _length_stats(v) for k, v in sorted(by_op.items())},
        },
        "generation": generation,
        "success": {
            "demos": len(rewarded),
            "successful": int(sum(rewarded)),
            "by_skill": {
                k: {"demos": len(v), "successful": int(sum(v))}
                for k, v in sorted(by_skill.items(), key=lambda kv: float(kv[0]))
            },
        },
        "attrs": {
            k: v for k, v in sc.attrs.items() if isinstance(v, (str, int, float, bool)) and k != "generation_stats"
        },
    }


def format_info(info: dict[str, Any]) -> str:
    """Human-readable form of `dataset_info`."""

    def stats(s: dict[str, float]) -> str:
        if not s["count"]:
            return "(empty)"
        return f"length {s['mean']:.1f} ± {s['std']:.1f} (min {s['min']}, max {s['max']})"

    lines = [f"file:     {info['path']}"]
    if info["env_name"]:
        lines.append(f"env:      {info['env_name']} (robosuite {info['env_version']}), action dim {info['action_dim']}")
        how = "recorded" if info["object_layout_from"] == LAYOUT_FIELD else "from env_version"
        lines.append(f"layout:   object in the {info['object_layout']} layout ({how}; see dataset convert-layout)")
    else:
        lines.append("env:      (no env metadata)")
    lines.append(f"demos:    {info['num_demos']}   samples: {info['num_samples']}   {stats(info['length']['all'])}")
    if info["obs"]:
        lines.append("observations" + ("" if info["has_next_obs"] else " (no next_obs)") + ":")
        width = max(len(k) for k in info["obs"])
        for key, spec in info["obs"].items():
            lines.append(f"  {key:<{width}}  {tuple(spec['shape'])!s:<14} {spec['dtype']}")
    else:
        lines.append("observations: none (raw states and actions: run `demolearn dataset extract-obs`)")
    if info["actions"]["min"]:
        lines.append("actions (min .. max per dim):")
        for i, (lo, hi) in enumerate(zip(info["actions"]["min"], info["actions"]["max"])):
            lines.append(f"  {i:>2}: {lo:+.3f} .. {hi:+.3f}")
    if info["filter_keys"]:
        lines.append("filter keys:")
        width = max(len(k) for k in info["filter_keys"])
        for key, count in info["filter_keys"].items():
            lines.append(f"  {key:<{width}}  {count:>5} demos  {stats(info['length']['by_filter_key'][key])}")
    else:
        lines.append("filter keys: none (make train/valid with `demolearn dataset split`)")
    for title, group in (("tier", "by_tier"), ("operator", "by_operator")):
        if info["length"][group]:
            lines.append(f"by {title}:")
            width = max(len(k) for k in info["length"][group])
            for key, s in info["length"][group].items():
                line = f"  {key:<{width}}  {s['count']:>5} demos  {stats(s)}"
                gen = info.get("generation", {}).get(key) if group == "by_operator" else None
                if gen and gen["attempts"]:
                    line += f"  (demonstrator success {gen['kept']}/{gen['attempts']} = {gen['success_rate']:.2f})"
                lines.append(line)
    succ = info["success"]
    if succ["demos"]:
        lines.append(
            f"successful demos (reward reaches 1): {succ['successful']}/{succ['demos']} "
            f"= {succ['successful'] / succ['demos']:.2f}"
        )
        for skill, v in succ["by_skill"].items():
            lines.append(f"  skill {skill:<5} {v['successful']:>4}/{v['demos']} = {v['successful'] / v['demos']:.2f}")
    return "\n".join(lines)
