"""Strategy level (SPEC 4, 5.2): CVAE strategy, opponents, matches, iterative learning.

Every number this package produces today comes from the PRIOR-BASED STROKE MODEL
(training.strategy.stroke_model), not from physics skill controllers.
"""
