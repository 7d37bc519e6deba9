"""The one data folder, laid out by stage.

Every stage reads and writes under ``data_root()``: the ``TT_DATA`` environment
variable, or ``data/`` at the repository root. The make targets pass ``DATA=...``
through to it. Sub-folders are fixed so stages find each other's outputs:

    sample/mocap/      synthetic captures (BVH, C3D) and their ground truth  (make fixtures)
    segments/          stroke segment lists                                  (make segment)
    motions/           retargeted reference motions + motion library manifest (make retarget)
    demos/             strategy demonstrations                               (make annotate)
    eval_cases/        ball-log evaluation cases                             (make ball-cases)
    checkpoints/       policy checkpoints                                    (make train-skills)
    reports/           evaluation reports                                    (make eval-skills)
"""
from __future__ import annotations

import os
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent

STAGE_DIRS = {
    "sample_mocap": "sample/mocap",
    "sample_video": "sample/video",
    "segments": "segments",
    "motions": "motions",
    "demos": "demos",
    "eval_cases": "eval_cases",
    "checkpoints": "checkpoints",
    "reports": "reports",
}


def data_root() -> Path:
    return Path(os.environ.get("TT_DATA", REPO_ROOT / "data")).resolve()


def stage_dir(stage: str, create: bool = False) -> Path:
    """The folder of one stage's outputs under the data root."""
    if stage not in STAGE_DIRS:
        raise KeyError(f"unknown stage {stage!r}; known: {', '.join(STAGE_DIRS)}")
    path = data_root() / STAGE_DIRS[stage]
    if create:
        path.mkdir(parents=True, exist_ok=True)
    return path
