"""The physics of the problem: beam geometry and the DVL error model, the model-free estimators (LS, MMSE), the speed metrics."""
