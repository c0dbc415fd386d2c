"""Scripts that explain a result rather than time one; run each from the repository root as
`python -m diagnostics.NAME ...` (diagnostics/README.md lists them)."""
