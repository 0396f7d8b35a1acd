"""hopper-mjx: the tensegrity hopper of Kurenkov, Hamed and Savin on MuJoCo MJX, trained with ARS."""

from __future__ import annotations

import importlib.metadata
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from hopper_mjx.env import ACTION_SIZE, OBS_SIZE, EnvParams, HopperEnv, State

__all__ = ["ACTION_SIZE", "OBS_SIZE", "EnvParams", "HopperEnv", "State"]

try:
    __version__ = importlib.metadata.version("hopper-mjx")
except importlib.metadata.PackageNotFoundError:  # the sources on sys.path, not installed
    __version__ = "unknown"
"""The installed version (pyproject.toml's), which `hopper-mjx --version` prints and every policy
file, evaluation and results file records."""


def __getattr__(name: str) -> Any:
    """The environment's names load on first use: importing a submodule that needs no JAX
    (`python -m hopper_mjx.report`) then does not pay for importing jax and mujoco."""
    if name in __all__:
        from hopper_mjx import env

        return getattr(env, name)
    raise AttributeError(f"module 'hopper_mjx' has no attribute {name!r}")
