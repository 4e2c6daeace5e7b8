"""The operator's vehicle in ``topside experiment``: zero the arm with the vehicle level, then tilt it.

A soft arm on a pitched ROV sags under its own weight, and a zero taken there records the sag as the IMUs'
mountings unless the nominal model knows it exactly (``topside calibrate`` pins it only as well as the arcs'
statics fit a bead chain: docs/EXPERIMENTS.md). With the vehicle level, gravity runs along the arm, which
stands straight, and the zero is exact; saved, it holds for the dive (the IMUs do not move on their beads).
So on a plant whose gravity is tilted (:func:`tilted`), the experiments do what the README tells an operator:
the twin starts level (:func:`level_plant`), the topside zeroes it, and the vehicle then tilts to the plant's
attitude over ``TILT_S`` (the twin's ``vehicle_tilt`` command) while the loop holds the arm straight, and settles
for ``TILT_SETTLE_S``, all before the experiment's windows (and before ``--calibrate``'s postures).
``topside experiment --zero-in-place`` zeroes the arm where the plant stands instead, sagging (the sag-aware zero
and ``topside calibrate`` then have to find the sag from statics).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from sim.plant import Plant

LEVEL = (0.0, 0.0, -1.0)
"""Gravity in the base frame with the vehicle level: along the arm, from its tip toward its base."""
TILT_S = 20.0
"""How long the vehicle takes to tilt from level to the plant's attitude."""
TILT_SETTLE_S = 10.0
"""How long the arm is held after the tilt before anything else."""
TILTED_DEG = 5.0
"""A plant whose gravity is further than this off the base axis is zeroed level first (a slack arm closer to it
barely sags; ``topside.calibrate.SAG_PLANE_MIN_DEG``)."""


def tilted(plant: Plant) -> bool:
    """Whether ``plant``'s gravity is further than ``TILTED_DEG`` off the base axis."""
    g = np.asarray(plant.mechanics.gravity_dir_base, dtype=float)
    return float(-g[2]) < math.cos(math.radians(TILTED_DEG)) * float(np.linalg.norm(g))


def level_plant(plant: Plant) -> Plant:
    """``plant`` with the vehicle level (its ``gravity_dir_base`` along the base axis)."""
    return dataclasses.replace(plant, mechanics=dataclasses.replace(plant.mechanics, gravity_dir_base=LEVEL))


def tilt_params(plant: Plant) -> dict[str, float]:
    """The ``vehicle_tilt`` command's parameters that take a level twin to ``plant``'s attitude."""
    g = np.asarray(plant.mechanics.gravity_dir_base, dtype=float)
    return {"gx": float(g[0]), "gy": float(g[1]), "gz": float(g[2]), "duration_s": TILT_S}


def starting_plant(plant: Plant, zero_level: bool) -> Plant:
    """What the twin starts as: ``plant`` level with ``zero_level``, else ``plant`` itself."""
    return level_plant(plant) if zero_level else plant


def tilt_to(plant: Plant, sim_command, advance) -> None:
    """After a level zero: tilt the vehicle to ``plant``'s attitude and hold the arm while it settles, through the
    driver's ``sim_command(action, **params)`` and ``advance(seconds)``."""
    sim_command("vehicle_tilt", **tilt_params(plant))
    advance(TILT_S + TILT_SETTLE_S)
