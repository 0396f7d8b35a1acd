"""hopper-mjx: the tensegrity hopper of Kurenkov, Hamed and Savin on MuJoCo MJX, trained with ARS."""

from hopper_mjx.env import ACTION_SIZE, OBS_SIZE, EnvParams, HopperEnv, State

__all__ = ["ACTION_SIZE", "OBS_SIZE", "EnvParams", "HopperEnv", "State"]
