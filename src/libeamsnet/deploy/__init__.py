"""Using the models: recordings, champions from the registry, predict (any beams missing), export to TorchScript."""
