"""MLflow: the store (URI, lock, retry, probes), runs and tags, the model flavor, the registry, publishing a stage, promotion."""
