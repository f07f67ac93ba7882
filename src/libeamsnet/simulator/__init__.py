"""The embedded 6-DOF AUV mission simulator, the project's default data source (docs/simulator.md).

config (params section ``simulator``) -> motion (plans, 6-DOF trajectory) + sea (waves, noise) ->
sensors (IMU, DVL) -> missions (both recording days, written in the BeamsNet layout).
"""

from .config import SimulatorConfig
from .missions import simulate, simulate_mission

__all__ = ["SimulatorConfig", "simulate", "simulate_mission"]
