"""mjx_grasp: safe reinforcement learning of FR5 grasping in MuJoCo MJX (DWL-PPO)."""

__version__ = "0.1.0"
