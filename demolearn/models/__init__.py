"""Networks: observation encoders, MLPs, action heads (deterministic, Gaussian, GMM)."""
