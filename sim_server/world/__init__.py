"""The pure world model: Khepera III geometry, IR sensor response, PyBullet and batch backends.

Nothing here imports ROS. Backends share `WorldConfig` and the sensor model in `sensor`.
"""

from sim_server.world.config import WorldConfig
from sim_server.world.khepera import KHEPERA

__all__ = ["KHEPERA", "WorldConfig"]
