"""The five table tennis skills, in the one order used everywhere (one-hot index).

SPEC section 1: 0 forehand drive, 1 forehand push, 2 forehand smash,
3 backhand drive, 4 backhand push.
"""
from __future__ import annotations

SKILLS = ("forehand_drive", "forehand_push", "forehand_smash", "backhand_drive", "backhand_push")

SKILL_INDEX = {name: i for i, name in enumerate(SKILLS)}


def skill_mismatch(skill, skill_index) -> str | None:
    """The problem with a (skill, skill_index) pair, or None when they agree."""
    if skill not in SKILL_INDEX:
        return f"unknown skill {skill!r}; known: {', '.join(SKILLS)}"
    if skill_index != SKILL_INDEX[skill]:
        return f"skill_index {skill_index} does not match skill {skill!r} (index {SKILL_INDEX[skill]})"
    return None
