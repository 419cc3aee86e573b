"""Argument checks shared by the environments."""

from __future__ import annotations

import os
from typing import Any

import numpy as np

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
