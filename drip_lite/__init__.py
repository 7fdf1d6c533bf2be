"""drip_lite: a notebook-first, CPU-friendly reproduction of DRIP (diffusion-refined planning with RL priors).

Importing the package registers the gymnasium environment ``drip_lite/Parking-v0``; the
entry point is a string, so nothing heavy is imported until ``gymnasium.make`` is called.
"""

from __future__ import annotations

import gymnasium

__version__ = "0.1.0"

ENV_ID = "drip_lite/Parking-v0"

if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="drip_lite.env:ParkingEnv")

__all__ = ["ENV_ID", "__version__"]
