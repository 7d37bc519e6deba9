"""Broadcast table tennis video to strategy demonstrations (o, c).

Not built yet: issue #6 (shots, camera calibration, 2D/3D ball, events, players,
demonstrations). Its output contract is ``data_schemas.demonstrations``.
"""
