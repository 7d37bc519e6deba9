"""The simulated table tennis world (issue 4).

ball      analytic ball: flight (drag, Magnus), bounces, paddle impacts, swept
          contact tests, per-step events; ``python -m training.sim.ball rollout``
env       TableTennisEnv: N worlds on mujoco.batch.Batch, two players, torch in/out
obs       observation layouts s (226), b (9), y (3), o (18)
referee   rally rules from events: who won the point
launch    random incoming balls for training; replay of evaluation cases
render    a rollout to MP4 with the ball's trail; ``python -m training.sim.render``
"""
