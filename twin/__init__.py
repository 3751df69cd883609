"""The virtualised twin: HIRO in MuJoCo, the table scene, the wrist camera and goal poses.

Imports ``perception`` only (the import rule: docs/architecture.md; tests/test_layering.py).
"""

import os

# Headless rendering through EGL (Mesa on a CPU machine) unless the user chose otherwise;
# MuJoCo reads this when first imported, so it is set before any twin module imports it.
os.environ.setdefault("MUJOCO_GL", "egl")
