"""Argument checks shared by the environments."""

from __future__ import annotations

import os
from typing import Any

import numpy as np
from gymnasium.logger import warn

RENDER_MODES = ("human", "rgb_array", "ansi")


def scenario_arg(scenario: Any) -> str:
    if isinstance(scenario, (str, os.PathLike)):
        return os.fspath(scenario)
    raise TypeError(f"scenario must be a name (A-D) or a path, got {type(scenario).__name__}")


def seed_arg(seed: Any, what: str = "seed") -> int | None:
    if seed is None:
        return None
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"{what} must be an int or None, got {type(seed).__name__}")
    seed = int(seed)
    if not 0 <= seed < 2**64:
        raise ValueError(f"{what} must be in [0, 2**64), got {seed}")
    return seed


def render_mode_arg(render_mode: Any) -> str | None:
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ValueError(
            f"render_mode must be None, 'human', 'rgb_array' or 'ansi', got {render_mode!r}"
        )
    return render_mode


def max_cycles_arg(max_cycles: Any) -> int | None:
    if max_cycles is None:
        return None
    if isinstance(max_cycles, bool) or not isinstance(max_cycles, (int, np.integer)):
        raise TypeError(f"max_cycles must be an int or None, got {type(max_cycles).__name__}")
    if not 1 <= int(max_cycles) < 2**32:
        raise ValueError(f"max_cycles must be at least 1, got {max_cycles}")
    return int(max_cycles)


def int_arg(name: str, value: Any, low: int, high: int) -> int:
    """An int keyword in ``[low, high]``: a TypeError for a non-int, a ValueError out of range
    (rather than the OverflowError of the native conversion)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an int, got {type(value).__name__}")
    if not low <= int(value) <= high:
        raise ValueError(f"{name} must be {low} to {high}, got {value}")
    return int(value)


def shape_args(window: Any, coarse: Any) -> tuple[int, int]:
    """The observation's ``window`` (odd, checked natively) and ``coarse`` keywords."""
    return int_arg("window", window, 1, 31), int_arg("coarse", coarse, 1, 16)


def render(core: Any, render_mode: str | None, maker: str) -> Any:
    """``render()`` of an env whose native core is ``core`` (made by ``xface.{maker}``)."""
    if render_mode is None:
        warn(f"render() called without a render_mode (xface.{maker}(render_mode=...))")
        return None
    if render_mode == "rgb_array":
        return core.render_rgb()
    if render_mode == "human":
        # Headless: the picture as text on the terminal.
        print(core.render_ansi(), flush=True)
        return None
    return core.render_ansi()
