"""Privileged-state scripted demonstrators, one module per task."""
