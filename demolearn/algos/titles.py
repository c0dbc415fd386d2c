"""The algorithms' names: command-line name -> display name, their one home (no torch: the CLI's help
and the study tables read it without loading the networks)."""

from __future__ import annotations

ALGO_TITLES: dict[str, str] = {
    "bc": "BC",
    "bc_rnn": "BC-RNN",
    "bc_transformer": "BC-Transformer",
    "hbc": "HBC",
    "bcq": "BCQ",
    "cql": "CQL",
    "iris": "IRIS",
    "iql": "IQL",
    "td3_bc": "TD3-BC",
    "diffusion_policy": "Diffusion Policy",
}
"""Every algorithm, in the order help texts and tables list them; `algos/<name>.py` implements each."""
