# Tiny skill-training config: `make demo` and the tests. Minutes on 2 CPU cores.
# Differs from the paper (configs/skills_paper.yaml) in size only: 16 worlds,
# 64-wide nets, 512 samples per update, a handful of updates, and a learning
# rate large enough to move in that many updates.
seed: 0
torch_threads: 1          # small nets: extra threads only contend on shared cores
env:
  num_envs: 16
  backend: cpu            # "warp" (MuJoCo Warp) is not built yet
  nthread: 2
  physics_steps: 4        # 120 Hz physics, 30 Hz control
held_out:
  hidden: [64, 64]
  steps: 200
  batch: 128
  lr: 0.002
imitation:
  policies: [forehand_drive, universal]   # "all" = every skill in the library + universal
  updates: 20
  checkpoint_every: 10
  eval_steps: 60          # deterministic evaluation before and after (2 s at 30 Hz)
  ppo:
    horizon: 32           # 16 x 32 = 512 samples per update
    lr: 0.0003
    epochs: 2
    minibatch_size: 256
  net:
    policy_hidden: [64, 64]
    value_hidden: [64, 64]
    disc_hidden: [64, 64]
    policy_variance: 0.0025
  ase:
    disc_lr: 0.0003
    disc_batch: 256
    episode_steps: 150
    latent_steps: [10, 60]
