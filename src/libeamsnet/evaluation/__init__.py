"""Evaluation of a trained variant against the references (LS-4, MMSE, IMU ablation), and the summary table."""
