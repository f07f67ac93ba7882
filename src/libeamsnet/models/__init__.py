"""LiBeamsNet: the configs, the network, its training (Lightning), checkpoints and inference; components/ holds the optimizers and dropout."""
