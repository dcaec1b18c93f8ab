"""The shipped configurations (TOML data, installed as ``planners.configs``): see README."""
