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
