"""Broadcast table tennis video to strategy demonstrations (o, c) (issue #6).

Built so far, each usable on its own:
- ``camera``: the pinhole camera (K with square pixels, radial distortion;
  R, t table -> camera), its JSON/YAML file, projection, the calibration from
  the ITTF table's named keypoints with unknown focal length
  (``calibrate_from_table``) and its warm-started update for slow pan, tilt
  and zoom (``track_camera``).
- ``ball3d``: the 3D ball trajectory from a timestamped 2D track through a
  calibrated camera, fitted to the project's ball physics
  (``reconstruct_ball_3d``; CLI ``python -m pipeline.video_annotation.ball3d``).

Not built yet: shot splitting, finding the table's keypoints in the frames,
2D ball detection and tracking, events, players, the demonstrations
(``data_schemas.demonstrations``), the review sheet, the synthetic video
fixture and ``make annotate``.
"""
