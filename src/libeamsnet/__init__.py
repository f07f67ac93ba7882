"""libeamsnet: recover an AUV's velocity when its DVL loses beams (LiBeamsNet, Cohen & Klein)."""

__version__ = "0.1.0"
