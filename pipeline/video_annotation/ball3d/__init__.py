"""3D ball trajectory from a 2D track through a calibrated camera.

``reconstruct_ball_3d(camera, times, uv)`` is the public entry (also usable on
its own, outside the video pipeline); ``python -m pipeline.video_annotation.ball3d``
is its command line.

Method. One camera sees the ball's direction, not its depth; the physics gives
the rest. The ball between paddle hits flies with the project's ball model
(``world.ball``: gravity, drag, Magnus, table bounce), so a segment is
fixed by its initial state (position, velocity, spin at its first observed
sample): 9 unknowns fitted by least squares so that the flown ball reprojects
onto the track. Gravity sets the metric scale and the table bounce (the ball
centre reaching z = r on the table) pins the depth; spin has a weak prior
(SPIN_PRIOR) because spin along the velocity does nothing in flight.

Modules (import each name from the module that owns it)::

    reconstruct  reconstruct_ball_3d, Trajectory (Segment, Bounce)
    track        TrackError, the track's checks, outliers, kinks and cut points
    geometry     rays of pixels, their table-plane points, the table's image axes
    guess        linear initial guesses of a flight
    flight_fit   the fit of one flight (robust least squares, its covariance)
    multistart   one flight through a whole stretch, started over a grid of
                 bounce times (short 25 fps tracks: no cut at a false kink),
                 per-point outliers dropped
    join         anchoring a poorly fixed flight at a hit
    parallel     the stretches between sure cuts shared with a forked child (jobs 2)
    cli          read_track, trajectory_csv, the command line (``__main__``)

The flights are ``world.ballistics.fly_through``: RK4 steps of at most
``world.ballistics.MAX_STEP`` = 0.05 s, interpolated at the samples, contacts
found on the arc: within 0.1 mm of the sim at a fine step over a second,
bounces included (tests/test_ballistics.py; 0.02 mm measured against a 0.1 ms
step). Few steps is what makes the fit fast: a flight of a batch of balls
costs a few numpy calls per step, whatever the batch size.
"""
from pipeline.video_annotation.ball3d.cli import read_track, trajectory_csv
from pipeline.video_annotation.ball3d.reconstruct import Trajectory, reconstruct_ball_3d
from pipeline.video_annotation.ball3d.track import TrackError

__all__ = ["TrackError", "Trajectory", "read_track", "reconstruct_ball_3d", "trajectory_csv"]
