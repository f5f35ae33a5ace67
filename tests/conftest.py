"""Test-wide settings: headless MuJoCo rendering must be chosen before mujoco is imported."""

import os

os.environ.setdefault("MUJOCO_GL", "osmesa")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
