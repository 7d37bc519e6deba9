import os

# Before anything imports mujoco: pick the headless GL backend (see training/__init__.py).
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("TT_PROGRESS", "0")
