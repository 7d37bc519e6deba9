# Overnight CPU skill training (2-16 cores, no GPU). Paper structure at a size a
# CPU moves in hours: 64 worlds, 256-wide nets, 4,096 samples per update.
# DIFFERS from skills_paper.yaml: sizes and a learning rate 30x larger (1e-5 moves
# far too little in a CPU's few million samples); everything else as the SPEC.
seed: 0
torch_threads: 1              # collection is serial per step: threads mostly contend
env:
  num_envs: 64
  backend: cpu
  nthread: 0
  physics_steps: 4
held_out:
  hidden: [256, 256]
  steps: 2000
  batch: 512
  lr: 0.001
imitation:
  policies: all
  # ~2,200 samples/s measured on 2 shared cores (bench/bench_train.py, 64 worlds)
  # with tiny nets; 2,000 updates x 4,096 = 8.2e6 samples per policy, about 1 h
  # each: about 6 h for the 6 policies. Fewer policies: set `policies`.
  updates: 2000
  checkpoint_every: 50
  eval_steps: 150         # deterministic evaluation before and after (fixed starts)
  ppo:
    horizon: 64               # 64 x 64 = 4,096 samples per update
    lr: 0.0003
    epochs: 4
    minibatch_size: 1024
  net:
    policy_hidden: [256, 256, 128]
    value_hidden: [256, 256, 128]
    disc_hidden: [256, 128]
    policy_variance: 0.0025
  ase:
    disc_lr: 0.0001
    disc_batch: 1024
    episode_steps: 300        # 10 s at 30 Hz (SPEC 500): most strokes are 1-2 s
    latent_steps: [10, 150]
ball_control:             # omega^i on each frozen pi^i (training.ball_control)
  policies: all           # every imitation policy above; "universal" is the ASE row's ball control
  # SPEC budget 4e9 samples per policy; here 1,000 updates x 2,048 decisions
  # (4,096 simulated control steps) per policy, roughly an hour on 2 cores.
  updates: 1000
  checkpoint_every: 50
  eval_episodes: 64       # deterministic episodes on fixed launches, before and after
  task:
    w_paddle: 0.8         # SPEC reward weights
    w_land: 0.8
    w_style: 0.2
    decision_steps: 2     # 15 Hz decisions over the 30 Hz imitation policy (SPEC)
    episode_steps: 90     # 3 s at 30 Hz (ours)
  ppo:
    horizon: 32           # decisions per world: 64 x 32 = 2,048 samples per update
    lr: 0.0003            # DIFFERS: SPEC 1e-5, too slow for a CPU's sample budget
    epochs: 4
    minibatch_size: 512
  net:
    policy_hidden: [256, 128]   # DIFFERS: SPEC [1024, 512]
    value_hidden: [256, 128]
    policy_variance: 0.01       # SPEC
mixer:                    # omega^m over pi^u and every skill with a ball control (training.mixer)
  skills: all
  updates: 1000
  checkpoint_every: 50
  eval_episodes: 60       # a multiple of the skills: each commanded equally often
  task:
    decision_steps: 2
    episode_steps: 90
    switch_prob: 0.05     # ours: a new random command per 15 Hz decision with this chance (switches within a rally)
  ppo:
    horizon: 32
    lr: 0.0003            # DIFFERS: SPEC 1e-5
    epochs: 4
    minibatch_size: 512
  net:
    policy_hidden: [256, 128]   # DIFFERS: SPEC [1024, 512]
    value_hidden: [256, 128]
    policy_variance: 0.01
