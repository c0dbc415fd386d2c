"""Algorithms: the base contract, the registry, and one module per algorithm."""
