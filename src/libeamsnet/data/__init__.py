"""Data: the sources (simulated, BeamsNet, A-KIT) and their download, the raw splits, the IMU windows, the Lightning DataModule."""
