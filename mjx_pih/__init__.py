"""mjx_pih: context-based meta-RL (PEARL with motion towards the hole) for peg-in-hole."""

import os

# Offscreen rendering on machines without a display: mujoco reads MUJOCO_GL when first
# imported (by the scene or the simulated robot), so it is chosen here, before any of them.
if not os.environ.get("DISPLAY"):
    os.environ.setdefault("MUJOCO_GL", "egl")
