"""Shipped configs: machine presets, env configs, train hyperparameters (read via worm_env.resources)."""
