"""MuJoCo is a lazy module in world.scene and world.humanoid: the video
pipeline's import does not load it, the simulator's first use does."""
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run(code: str) -> str:
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                          env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert done.returncode == 0, done.stderr
    return done.stdout.split()


def test_annotate_does_not_load_mujoco_and_the_scene_still_builds():
    out = _run("import sys\n"
               "import pipeline.video_annotation.annotate\n"
               "print('mujoco._structs' in sys.modules)\n"
               "from world import scene\n"
               "import mujoco\n"
               "m = scene.build_model()\n"
               "print('mujoco._structs' in sys.modules, isinstance(m, mujoco.MjModel), m.ngeom > 10)\n")
    assert out == ["False", "True", "True", "True"]


def test_lazy_import_gives_the_module_already_imported():
    out = _run("import json, sys\n"
               "from world import lazy_import\n"
               "print(lazy_import('json') is json, lazy_import('mujoco') is sys.modules['mujoco'])\n")
    assert out == ["True", "True"]
