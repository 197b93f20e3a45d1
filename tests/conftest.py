"""Test-wide settings, set before any test module imports mujoco."""

import os

# The simulated robot renders offscreen; mujoco picks its GL backend when first imported.
os.environ.setdefault("MUJOCO_GL", "egl")
