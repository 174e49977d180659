"""The paper's hybrid model of the wheeled three-link snake (Yona & Or).

numpy/scipy only; nothing here imports MuJoCo.
"""

from analytic.gaits import PRESETS, Gait, preset_gait
from analytic.robot import RobotParams

__all__ = ["Gait", "preset_gait", "PRESETS", "RobotParams"]
