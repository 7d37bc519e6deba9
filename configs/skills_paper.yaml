# Paper-scale skill training (SPEC section 4 hyper-parameters). Needs a GPU
# simulator for its throughput; see the differences marked "DIFFERS".
seed: 0
torch_threads: 8
env:
  # DIFFERS: the paper ran IsaacGym with ~4096 worlds; 258,944 tuples per update
  # = 4096 worlds x 63 steps (rounded: 4096 x 63.2). backend "warp" (MuJoCo Warp)
  # is not built yet, so this config runs on "cpu" at a fraction of the speed.
  num_envs: 4096
  backend: cpu
  nthread: 0
  physics_steps: 4            # 120 Hz physics, 30 Hz imitation control (SPEC)
held_out:
  hidden: [1024, 512]         # ours: the paper gives no D_test architecture; the D trunk's
  steps: 5000
  batch: 4096
  lr: 0.0001
imitation:
  policies: all               # 5 skills + universal (SPEC)
  # 2e9 samples per policy (SPEC budget) / 258,048 per update ~ 7,750 updates
  updates: 7750
  checkpoint_every: 50
  eval_steps: 300         # deterministic evaluation before and after (fixed starts)
  ppo:
    horizon: 63               # 4096 x 63 = 258,048 tuples per update (SPEC: 258,944)
    gamma: 0.99
    lam: 0.95
    clip: 0.2
    lr: 0.00001               # SPEC
    epochs: 5                 # ours: the paper does not say; rsl_rl-style default
    minibatch_size: 16384     # SPEC policy minibatch
  net:
    policy_hidden: [1024, 1024, 512]   # SPEC
    value_hidden: [1024, 1024, 512]    # SPEC
    disc_hidden: [1024, 512]           # ours: the paper does not give the D/q trunk (ASE's)
    policy_variance: 0.0025            # SPEC fixed diagonal covariance
  ase:
    latent_dim: 64            # SPEC
    beta: 0.5                 # SPEC
    grad_penalty: 5.0         # SPEC
    diversity_weight: 0.01    # SPEC
    disc_lr: 0.00001          # ours: the policy's
    disc_batch: 4096          # SPEC
    episode_steps: 500        # SPEC
    latent_steps: [10, 150]   # ours: ASE's resampling interval
