"""Training: run configs, the loop, evaluation rollouts, checkpoints, policy selection, logs."""
