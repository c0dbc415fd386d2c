"""The paper's studies (sections 4.1-4.6) as data: one StudySpec each, at the paper's full size.

Each is cut down from the command line with `spec.ScaleOptions` (`--tasks`, `--datasets`,
`--algos`, `--seeds`, `--profile`, `--num-demos`). Specs that share runs with `core` (the
ablations' `default` variant, `selection`) expand to the very same configs, hence the same run
hashes: in one database those runs are trained once, and `selection` trains nothing that `core`
has already trained.
"""

from __future__ import annotations

from collections.abc import Callable

from demolearn.algos.presets import ObsSpace
from demolearn.envs.tasks import DatasetType
from demolearn.errors import DemolearnError
from demolearn.study.spec import Criterion, DatasetEntry, StudySpec, Variant
from demolearn.train.observations import ObsVariant

ALGOS = ("bc", "bc_rnn", "bcq", "cql", "hbc", "iris")
"""The paper's six algorithms."""
LATER_ALGOS = ("bc_transformer", "diffusion_policy", "iql", "td3_bc")
"""robomimic's algorithms since the paper (0.3-0.5); `core` carries them beside the paper's six
(`--algos bc,bc_rnn,bcq,cql,hbc,iris` gives the paper's grid)."""
PH, MH, MG, PAIRED = DatasetType.PH, DatasetType.MH, DatasetType.MG, DatasetType.PAIRED
BOTH = (ObsSpace.LOW_DIM, ObsSpace.IMAGE)
CORE_DATASETS = (
    (MG, ("lift", "can")),
    (PH, ("lift", "can", "square", "transport", "tool_hang")),
    (MH, ("lift", "can", "square", "transport")),
)
"""The paper's datasets, in its table order (MG, PH, MH)."""
TIER_SUBSETS = ("worse", "okay", "better", "worse_okay", "worse_better", "okay_better")
TRANSPORT_SUBSETS = ("worse_worse", "okay_okay", "better_better", "worse_okay", "worse_better", "okay_better")
"""MH filter keys (`demos.recipes.make_masks`); Transport's MH operators come in pairs."""
LOW_DIM_ONLY_ALGOS = ({"algo": "hbc", "obs_space": "image"}, {"algo": "iris", "obs_space": "image"})
"""The paper trains HBC and IRIS on low-dim observations only (appendix D.2)."""


def _datasets(
    groups: tuple[tuple[DatasetType, tuple[str, ...]], ...], subsets: tuple[str, ...] = ("",)
) -> tuple[DatasetEntry, ...]:
    return tuple(DatasetEntry(task=t, type=kind, subsets=subsets) for kind, tasks in groups for t in tasks)


def core() -> StudySpec:
    """Tables 1 and 3 (and appendix rb_image): every algorithm on every dataset, plus robomimic's
    later algorithms (low-dim and image, as robomimic trains them)."""
    no_image_cql = tuple({"algo": "cql", "obs_space": "image", "task": t} for t in ("square", "transport", "tool_hang"))
    return StudySpec(
        name="core",
        description="algorithms x dataset types x tasks, low-dim and image "
        "(tables core_low_dim_all, core_image_all, rb_image)",
        datasets=_datasets(CORE_DATASETS),
        algos=ALGOS + LATER_ALGOS,
        obs_spaces=BOTH,
        exclude=LOW_DIM_ONLY_ALGOS + no_image_cql,
    )


def mh_quality() -> StudySpec:
    """Table 2 (and appendix subopt tables): MH operator-quality subsets and Can-Paired."""
    datasets = tuple(DatasetEntry(task=t, type=MH, subsets=TIER_SUBSETS) for t in ("lift", "can", "square")) + (
        DatasetEntry(task="transport", type=MH, subsets=TRANSPORT_SUBSETS),
        DatasetEntry(task="can", type=PAIRED),
    )
    no_image_rl = tuple({"algo": a, "obs_space": "image", "dataset": "mh"} for a in ("bcq", "cql"))
    return StudySpec(
        name="mh-quality",
        description="worse / okay / better MH subsets, their pairs and "
        "Can-Paired (tables subopt, subopt-image, subopt_comp)",
        datasets=datasets,
        algos=ALGOS,
        obs_spaces=BOTH,
        exclude=LOW_DIM_ONLY_ALGOS + no_image_rl,
    )


def dataset_size() -> StudySpec:
    """Section 4.6: BC-RNN on 20% / 50% / 100% of the PH and MH datasets."""
    groups = ((PH, ("lift", "can", "square", "transport")), (MH, ("lift", "can", "square", "transport")))
    return StudySpec(
        name="dataset-size",
        description="BC-RNN on 20% / 50% / 100% of PH and MH (tables ds_size_low_dim_se, ds_size_low_dim_mh)",
        datasets=_datasets(groups, ("20_percent", "50_percent", "")),
        algos=("bc_rnn",),
        obs_spaces=BOTH,
    )


def obs_ablation() -> StudySpec:
    """Section 4.3: BC-RNN with +EEF vel, +Joint, -Rand, -Wrist observations."""
    variants = tuple(Variant(name=v.value, obs_variant=v) for v in ObsVariant)
    groups = ((PH, ("square", "transport")), (MH, ("square", "transport")))
    return StudySpec(
        name="obs-ablation",
        description="BC-RNN with +EEF vel, +Joint, -Rand, -Wrist (tables obs, obs-comp)",
        datasets=_datasets(groups),
        algos=("bc_rnn",),
        obs_spaces=BOTH,
        variants=variants,
    )


def hyper_ablation() -> StudySpec:
    """Section 4.4: BC-RNN with a larger LR, no GMM, a larger MLP, a shallow conv trunk, a smaller RNN."""
    low, image = (ObsSpace.LOW_DIM,), (ObsSpace.IMAGE,)
    variants = (
        Variant(name="default"),
        Variant(name="larger_lr", set={"train.lr": "1e-3"}),
        Variant(name="no_gmm", set={"algo_config.head.kind": "deterministic"}),
        Variant(name="larger_mlp", set={"algo_config.actor_layers": "[1024,1024]"}, obs_spaces=low),
        Variant(name="shallow_conv", set={"obs.image_encoder": "shallow_conv"}, obs_spaces=image),
        Variant(name="smaller_rnn", set={"algo_config.rnn_hidden": "100"}, obs_spaces=low),
        Variant(name="smaller_rnn", set={"algo_config.rnn_hidden": "400"}, obs_spaces=image),
    )
    groups = ((PH, ("square", "transport")), (MH, ("square", "transport")))
    return StudySpec(
        name="hyper-ablation",
        description="BC-RNN: larger LR, no GMM, larger MLP, shallow conv, smaller RNN (table hyper)",
        datasets=_datasets(groups),
        algos=("bc_rnn",),
        obs_spaces=BOTH,
        variants=variants,
    )


def selection() -> StudySpec:
    """Section 4.5: best vs lowest validation loss vs last checkpoint; the runs are core's."""
    return StudySpec(
        name="selection",
        description="best vs lowest validation loss vs last, read from core's "
        "runs: no extra training (table valid-full)",
        datasets=_datasets(((PH, ("square", "transport")),)),
        algos=("bc", "bc_rnn"),
        obs_spaces=BOTH,
        criteria=(Criterion.BEST, Criterion.LOWEST_VALID_LOSS, Criterion.LAST),
    )


BUILTINS: dict[str, Callable[[], StudySpec]] = {
    "core": core,
    "mh-quality": mh_quality,
    "dataset-size": dataset_size,
    "obs-ablation": obs_ablation,
    "hyper-ablation": hyper_ablation,
    "selection": selection,
}


def builtin_spec(name: str) -> StudySpec:
    if name not in BUILTINS:
        raise DemolearnError(f"unknown study '{name}'", f"use a .toml file or one of {', '.join(BUILTINS)}")
    return BUILTINS[name]()
