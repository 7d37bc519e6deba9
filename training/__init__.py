"""The humanoid, the table tennis world and the trainers.

MuJoCo chooses its OpenGL backend when it is first imported; machines here have no
display, so default to EGL (Mesa renders on the CPU) unless the user chose one.
"""
import os

os.environ.setdefault("MUJOCO_GL", "egl")
