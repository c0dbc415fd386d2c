"""Dataset recipes (paper section 3.2, appendix B) as job lists and filter keys.

- `ph`: one proficient operator (Transport: a proficient pair), 200 demos (Transport 300).
- `mh`: six operators x 50, two per tier (Transport: the paper's six operator pairings x 50).
- `paired` (Can): 100 initial states, each demonstrated once successfully and once with the can
  tossed out of the workspace.
- `mg` (Lift, Can): fixed-length 150-step rollouts of the task's graded "checkpoints" (`demos.mg`:
  the scripted demonstrator as a stochastic policy, Gaussian action noise and plan errors that
  shrink with skill), 5 for Lift and 13 for Can as the paper's SAC checkpoints, equally many
  rollouts from each; each rollout records its checkpoint's `skill` and index (docs/datasets.md).

Filter keys are named as robomimic names them: `train` / `valid` (90 / 10, sampled per operator;
per checkpoint for MG), tiers and tier pairs for MH, `20_percent` / `50_percent` (sampled per
operator or checkpoint), and
`<key>_train` / `<key>_valid` for each of those.
"""

from __future__ import annotations

from collections import defaultdict
from enum import Enum

import numpy as np

from demolearn.demos.generate import DemoJob
from demolearn.demos.mg import MG_LENGTH, MG_TASKS
from demolearn.demos.profiles import MACHINE, MULTI_HUMAN, PROFICIENT, Tier
from demolearn.errors import DemolearnError


class Recipe(str, Enum):
    PH = "ph"
    MH = "mh"
    MG = "mg"
    PAIRED = "paired"


TRANSPORT_PAIRS = (
    ("better_1", "better_2"),
    ("okay_1", "okay_2"),
    ("worse_1", "worse_2"),
    ("worse_1", "better_1"),
    ("okay_1", "better_2"),
    ("worse_2", "okay_2"),
)
"""Transport MH: Better-Better, Okay-Okay, Worse-Worse, Worse-Better, Okay-Better, Worse-Okay."""


def default_num_demos(task: str, recipe: Recipe) -> int:
    if recipe is Recipe.PH:
        return 300 if task == "transport" else 200
    if recipe is Recipe.PAIRED:
        return 200
    return 300


def make_jobs(task: str, recipe: Recipe | str, num_demos: int | None = None, seed: int = 0) -> list[DemoJob]:
    recipe = Recipe(recipe)
    n = num_demos if num_demos is not None else default_num_demos(task, recipe)
    if n < 1:
        raise DemolearnError(f"--num-demos {n}", "ask for at least 1 demo")
    two_arm = task == "transport"
    if recipe is Recipe.PH:
        partner = PROFICIENT.operator_id if two_arm else None
        return [DemoJob(i, PROFICIENT.operator_id, partner_id=partner) for i in range(n)]
    if recipe is Recipe.MH:
        groups: list[tuple[str, str | None]]
        if two_arm:
            groups = [(a, b) for a, b in TRANSPORT_PAIRS]
        else:
            if task == "tool_hang":
                raise DemolearnError("the paper has no Tool Hang MH dataset", "use --recipe ph")
            groups = [(p.operator_id, None) for p in MULTI_HUMAN]
        jobs = []
        for i in range(n):
            op, partner = groups[i * len(groups) // n]
            jobs.append(DemoJob(i, op, partner_id=partner))
        return jobs
    if recipe is Recipe.PAIRED:
        if task != "can":
            raise DemolearnError(f"the paired recipe is defined for Can only, not '{task}'", "use --task can")
        if n % 2:
            raise DemolearnError(f"--num-demos {n} is odd", "paired demos come in pairs: give an even number")
        jobs = []
        for pair in range(n // 2):
            init = int(np.random.SeedSequence([seed, 7919, pair]).generate_state(1)[0])
            jobs.append(DemoJob(2 * pair, PROFICIENT.operator_id, "success", init_seed=init))
            jobs.append(DemoJob(2 * pair + 1, PROFICIENT.operator_id, "toss", init_seed=init))
        return jobs
    if task not in ("lift", "can"):
        raise DemolearnError(f"the paper has MG datasets for Lift and Can only, not '{task}'", "use --task lift or can")
    mg = MG_TASKS[task]  # equally many rollouts per checkpoint, in saving order
    jobs = []
    for i in range(n):
        c = i * len(mg.skills) // n
        jobs.append(DemoJob(i, MACHINE.operator_id, fixed_length=MG_LENGTH, skill=mg.skills[c], checkpoint=c))
    return jobs


def _split_per_group(names_by_group: dict[str, list[str]], frac: float, rng: np.random.Generator) -> list[str]:
    picked: list[str] = []
    for group in sorted(names_by_group):
        names = names_by_group[group]
        k = max(1, round(frac * len(names))) if names else 0
        picked += [names[i] for i in sorted(rng.choice(len(names), size=k, replace=False))]
    return picked


def make_masks(written: list[tuple[DemoJob, str]], recipe: Recipe | str, seed: int = 0) -> dict[str, list[str]]:
    """robomimic-named filter keys for a generated dataset."""
    recipe = Recipe(recipe)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 424242]))
    by_op: dict[str, list[str]] = defaultdict(list)
    for job, name in written:
        group = job.operator_id if job.partner_id is None else f"{job.operator_id}+{job.partner_id}"
        if recipe is Recipe.PAIRED:
            group = job.variant
        elif recipe is Recipe.MG:  # subsets and splits keep the mix of checkpoints
            group = f"checkpoint_{job.checkpoint}"
        by_op[group].append(name)
    masks: dict[str, list[str]] = {}
    if recipe is Recipe.MH:
        tier_of: dict[str, set[str]] = defaultdict(set)
        for job, name in written:
            tiers = {_tier(job.operator_id)} | ({_tier(job.partner_id)} if job.partner_id else set())
            key = "_".join(sorted(tiers, key=_TIER_ORDER.index)) if len(tiers) > 1 else tiers.pop()
            tier_of[key].add(name)
        if all(job.partner_id is None for job, _ in written):
            for t in Tier:
                masks[t.value] = sorted(tier_of[t.value])
            for a, b in (("worse", "okay"), ("worse", "better"), ("okay", "better")):
                masks[f"{a}_{b}"] = sorted(tier_of[a] | tier_of[b])
        else:  # Transport: each pairing is its own subset
            for key, members in tier_of.items():
                masks[key if "_" in key else f"{key}_{key}"] = sorted(members)
    masks["20_percent"] = _split_per_group(by_op, 0.2, rng)
    masks["50_percent"] = _split_per_group(by_op, 0.5, rng)
    all_names = [name for _, name in written]
    masks_with_splits: dict[str, list[str]] = {}
    for key, names in [("", all_names), *masks.items()]:
        subset = set(names)
        groups = {g: [n for n in ns if n in subset] for g, ns in by_op.items()}
        valid = set(_split_per_group({g: ns for g, ns in groups.items() if ns}, 0.1, rng))
        train = [n for n in names if n not in valid]
        prefix = f"{key}_" if key else ""
        if key:
            masks_with_splits[key] = sorted(subset)
        masks_with_splits[f"{prefix}train"] = train
        masks_with_splits[f"{prefix}valid"] = sorted(valid)
    return masks_with_splits


_TIER_ORDER = ["worse", "okay", "better"]


def _tier(operator_id: str | None) -> str:
    from demolearn.demos.profiles import PROFILES

    assert operator_id is not None
    return PROFILES[operator_id].tier.value
