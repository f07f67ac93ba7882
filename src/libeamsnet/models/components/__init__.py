"""Building blocks of the training step: the optimizers and the dropout layer."""
