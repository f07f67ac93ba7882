"""Optuna studies: the config and search space, storages and workers, one trial, the study loop, MLflow runs and plots."""
