"""ASE-style imitation (SPEC section 4): pi(a | s, z) with a 64-d unit latent.

    ImitationTask      the Task (training.ppo) on TableTennisEnv: one humanoid per
                       world (no opponent), latent z per world resampled every
                       few steps, reference state initialisation, early termination
    ase_reward         r = -log(1 - D) + beta * kappa * z . mu   (beta 0.5)
    gradient_penalty   w * E ||d logit / d x||^2 on reference transitions (w 5)
    diversity_loss     ASE's: (1 - |mu(s,z) - mu(s,z')|^2 / (0.5 - 0.5 z.z'))^2, weight 0.01
    ImitationTrainer   PPO + the discriminator/encoder, one update = collect,
                       discriminator epochs, PPO epochs

Discriminator input: a transition (f_t, f_t+1) of training.motions.frame_features,
the same function for reference motions and the sim.

Actions: PD targets = DEFAULT_POSE + a * half the joint range, so a = 0 stands
in the default pose and the fixed std 0.05 (variance 0.0025) is 5 % of each
joint's half range.

Early termination (our contact test, no contact parsing): the pelvis below
``fall_height`` above the floor, or the origin of any body but the feet and
shins below ``contact_height`` (a hand, the head or the torso on the floor).
"""
from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import torch
from torch import nn

from data_schemas import checkpoint_meta
from training import humanoid, scene
from training.motions import FEAT_DIM, PAIR_DIM, MotionSet, frame_features
from training.networks import DiscEncoder, GaussianPolicy, ValueNet
from training.ppo import PPO, PPOConfig, RunningNorm
from training.sim import obs as sim_obs
from training.sim.env import EnvConfig, TableTennisEnv

LATENT_DIM = 64
STYLE_CAP = -math.log(1e-4)     # ASE's clamp of the style reward -log(1 - D)
_CAN_TOUCH = {"right_foot", "left_foot", "right_shin", "left_shin"}
_LOW = np.array([i for i, b in enumerate(humanoid.BODY_NAMES) if b not in _CAN_TOUCH])   # may not touch the floor


@dataclasses.dataclass
class ImitationConfig:
    latent_dim: int = LATENT_DIM
    beta: float = 0.5               # encoder reward weight (SPEC)
    kappa: float = 1.0              # vMF concentration of q(z | s, s')
    grad_penalty: float = 5.0       # on reference samples (SPEC)
    diversity_weight: float = 0.01  # (SPEC)
    latent_init_gain: float = 1.0   # x the policy's first-layer weights on z at init (see ImitationTrainer)
    encoder_weight: float = 1.0
    logit_reg: float = 0.01         # L2 on the discriminator head (keeps logits bounded)
    disc_lr: float = 1e-5
    disc_batch: int = 4096          # (SPEC)
    disc_epochs: int = 1
    latent_steps: tuple = (10, 150)  # z resampled every uniform [lo, hi] control steps
    episode_steps: int = 500        # (SPEC episode length)
    fall_height: float = 0.5        # m, pelvis above the floor
    contact_height: float = 0.15    # m, body origins (not feet/shins) above the floor
    rsi: bool = True


def sample_latent(n: int, dim: int, gen: torch.Generator | None = None) -> torch.Tensor:
    return nn.functional.normalize(torch.randn(n, dim, generator=gen), dim=-1)


# ----------------------------------------------------------------------------- losses
def ase_reward(logit: torch.Tensor, mu: torch.Tensor, z: torch.Tensor, beta: float = 0.5,
               kappa: float = 1.0) -> torch.Tensor:
    """-log(1 - D) + beta log q(z | s, s'), D = sigmoid(logit), log q = kappa z . mu (+ const).

    -log(1 - sigmoid(l)) = softplus(l); clamped as ASE does at -log(1e-4)."""
    style = nn.functional.softplus(logit).clamp(max=STYLE_CAP)
    return style + beta * kappa * (z * mu).sum(-1)


def gradient_penalty(disc: DiscEncoder, x_ref: torch.Tensor, weight: float = 5.0) -> torch.Tensor:
    """weight * mean over samples of |d logit / d x|^2 at reference transitions."""
    x = x_ref.detach().requires_grad_(True)
    (g,) = torch.autograd.grad(disc.logit(x).sum(), x, create_graph=True)
    return weight * g.pow(2).sum(-1).mean()


def disc_loss(disc: DiscEncoder, x_ref, x_agent, z_agent, cfg: ImitationConfig):
    """BCE (reference 1, policy 0) + gradient penalty + encoder loss + logit regulariser."""
    bce = nn.functional.binary_cross_entropy_with_logits
    l_ref = disc.logit(x_ref)
    l_agent, mu = disc(x_agent)
    d = 0.5 * (bce(l_ref, torch.ones_like(l_ref)) + bce(l_agent, torch.zeros_like(l_agent)))
    gp = gradient_penalty(disc, x_ref, cfg.grad_penalty)
    enc = -(z_agent * mu).sum(-1).mean()
    reg = disc.disc_head.weight.pow(2).sum()
    loss = d + gp + cfg.encoder_weight * enc + cfg.logit_reg * reg
    stats = {"disc_loss": d.item(), "grad_penalty": gp.item(), "enc_loss": enc.item(),
             "disc_acc_ref": (l_ref > 0).float().mean().item(), "disc_acc_agent": (l_agent < 0).float().mean().item()}
    return loss, stats


def diversity_loss(policy: GaussianPolicy, obs: torch.Tensor, latent_dim: int, weight: float = 0.01):
    """ASE's diversity objective: actions should move as far apart as the latents do.

    obs = [normalised s, z] (z last, not normalised), so swapping z is a slice."""
    z = obs[:, -latent_dim:]
    z2 = sample_latent(obs.shape[0], latent_dim).to(obs)
    mu = policy(obs).clamp(-1, 1)
    mu2 = policy(torch.cat([obs[:, :-latent_dim], z2], -1)).clamp(-1, 1)
    a_diff = (mu - mu2).pow(2).mean(-1)
    z_diff = 0.5 - 0.5 * (z * z2).sum(-1)
    loss = (1.0 - a_diff / (z_diff + 1e-5)).pow(2).mean()
    return weight * loss, {"diversity_loss": loss.item()}


# ----------------------------------------------------------------------------- task
def fallen(body_pos: np.ndarray, fall_height: float, contact_height: float) -> np.ndarray:
    """(N,) the early-termination test on world body positions (N, bodies, 3): the
    pelvis below ``fall_height`` or a body other than the feet and shins below
    ``contact_height`` above the floor."""
    height = body_pos[:, :, 2] - scene.FLOOR_Z
    return (height[:, 0] < fall_height) | (height[:, _LOW] < contact_height).any(1)


class ImitationTask:
    """TableTennisEnv as a PPO Task for one skill's (or all skills') imitation."""

    def __init__(self, motions: MotionSet, env_cfg: EnvConfig, cfg: ImitationConfig, seed: int = 0):
        env_cfg = dataclasses.replace(env_cfg, opponent=False, max_time=1e9, seed=seed)
        self.env = TableTennisEnv(env_cfg)
        self.motions, self.cfg = motions, cfg
        self.num_envs = n = env_cfg.num_envs
        self.obs_dim, self.act_dim = sim_obs.S_DIM + cfg.latent_dim, humanoid.NUM_JOINTS
        self.rng = np.random.default_rng(seed + 1)
        self.gen = torch.Generator().manual_seed(seed + 2)
        self.p = self.env.players[0]
        lo, hi = humanoid.JOINT_RANGES[:, 0], humanoid.JOINT_RANGES[:, 1]
        self.act_offset = torch.tensor(humanoid.DEFAULT_POSE, dtype=torch.float32)
        self.act_scale = torch.tensor((hi - lo) / 2, dtype=torch.float32)
        self.z = torch.zeros(n, cfg.latent_dim)
        self.z_left = np.zeros(n, int)
        self.t = np.zeros(n, int)
        self.feat = np.zeros((n, FEAT_DIM))   # each world's last frame features

    # -- state
    def _reset(self, ids: np.ndarray) -> None:
        if ids.size == 0:
            return
        env = self.env
        env.reset(ids)
        if self.cfg.rsi:   # reference state initialisation: a random frame of a random motion
            mi, fi = self.motions.sample_frames(self.rng, ids.size)
            frames = [(self.motions.motions[i], j) for i, j in zip(mi, fi)]
            env.set_player_state(ids, 0, *(np.stack([getattr(m, key)[j] for m, j in frames]) for key in (
                "root_pos", "root_quat", "root_lin_vel", "root_ang_vel", "dof_pos", "dof_vel")))
        self.t[ids] = 0
        self._new_latent(ids)

    def _new_latent(self, ids) -> None:
        ids = np.asarray(ids)
        if ids.size == 0:
            return
        self.z[ids] = sample_latent(ids.size, self.cfg.latent_dim, self.gen)
        lo, hi = self.cfg.latent_steps
        self.z_left[ids] = self.rng.integers(lo, hi + 1, ids.size)

    def _observe(self):
        ob = self.env.observe()[0]
        st = self.env.state()[0]
        return ob.s, st

    def reset(self) -> torch.Tensor:
        self._reset(np.arange(self.num_envs))
        s, st = self._observe()
        self.feat = frame_features(st["pos"], st["mat"])
        return torch.cat([s, self.z], -1)

    def step(self, action: torch.Tensor):
        targets = self.act_offset + self.act_scale * action.detach().cpu()
        z_used = self.z.clone()
        res = self.env.step(targets)
        st = self.env.state()[0]
        feat = frame_features(st["pos"], st["mat"])
        pair = torch.from_numpy(np.concatenate([self.feat, feat], -1)).float()
        self.t += 1
        fell = fallen(st["pos"], self.cfg.fall_height, self.cfg.contact_height) | self.env.stalled
        trunc = (self.t >= self.cfg.episode_steps) & ~fell
        done = np.flatnonzero(fell | trunc)
        s = res.obs[0].s
        self.z_left -= 1
        self._new_latent(np.flatnonzero((self.z_left <= 0) & ~(fell | trunc)))
        if done.size:
            self._reset(done)
            s2, st2 = self._observe()
            s = s2   # observe() covers every world; the others are unchanged
            feat[done] = frame_features(st2["pos"][done], st2["mat"][done])
        self.feat = feat
        obs = torch.cat([s, self.z], -1)
        info = {"disc_obs": pair, "z": z_used}
        return obs, None, torch.from_numpy(fell), torch.from_numpy(trunc), info


@torch.no_grad()
def evaluate(agent: PPO, task: ImitationTask, steps: int, scorer=None) -> dict:
    """Deterministic rollout (mean actions, RSI starts): a yardstick that does not
    move with training, unlike the policy's own discriminator reward.

    falls_per_s: early terminations per world-second; d_test_score: the mean of
    ``scorer(transitions)`` (a held-out discriminator's probability) over
    every transition."""
    obs = task.reset()
    falls, scores = 0.0, []
    for _ in range(steps):
        obs, _, term, _, info = task.step(agent.act(obs, deterministic=True))
        falls += term.float().sum().item()
        if scorer is not None:
            scores.append(scorer(info["disc_obs"]))
    out = {"falls_per_s": falls / (task.num_envs * steps * task.env.control_dt)}
    if scores:
        out["d_test_score"] = torch.cat(scores).mean().item()
    return out


# ----------------------------------------------------------------------------- trainer
@dataclasses.dataclass
class NetConfig:
    policy_hidden: tuple = (1024, 1024, 512)
    value_hidden: tuple = (1024, 1024, 512)
    disc_hidden: tuple = (1024, 512)
    policy_variance: float = 0.0025


class ImitationTrainer:
    """One imitation policy (a skill or universal): PPO + discriminator/encoder."""

    def __init__(self, task: ImitationTask, motions: MotionSet, cfg: ImitationConfig, net: NetConfig,
                 ppo_cfg: PPOConfig, seed: int = 0):
        self.task, self.motions, self.cfg = task, motions, cfg
        self.rng = np.random.default_rng(seed + 3)
        policy = GaussianPolicy(task.obs_dim, task.act_dim, net.policy_hidden, net.policy_variance)
        # A unit z in 64-d has components ~0.125 beside ~1 for the normalised s, so
        # at init the policy hardly depends on z; once it ignores z the diversity
        # gradient (quadratic in the action difference) vanishes too. A gain > 1
        # starts it z-dependent (ours; 1 = the plain init).
        with torch.no_grad():
            policy.mean_net[0].weight[:, -cfg.latent_dim:] *= cfg.latent_init_gain
        value = ValueNet(task.obs_dim, net.value_hidden)
        self.ppo = PPO(policy, value, ppo_cfg, norm_dim=sim_obs.S_DIM)
        self.disc = DiscEncoder(PAIR_DIM, cfg.latent_dim, net.disc_hidden)
        self.disc_optim = torch.optim.Adam(self.disc.parameters(), lr=cfg.disc_lr)
        self.grad_sync = None   # like PPO.grad_sync, for the discriminator step (training.distributed)
        self.obs = task.reset()

    @torch.no_grad()
    def reward(self, st) -> torch.Tensor:
        x, z = st.extras["disc_obs"], st.extras["z"]
        logit, mu = self.disc(x.reshape(-1, x.shape[-1]))
        r = ase_reward(logit, mu, z.reshape(-1, z.shape[-1]), self.cfg.beta, self.cfg.kappa)
        return r.reshape(x.shape[:2])

    def train_disc(self, st) -> dict:
        x_agent = st.extras["disc_obs"].reshape(-1, PAIR_DIM)
        z_agent = st.extras["z"].reshape(-1, self.cfg.latent_dim)
        n = x_agent.shape[0]
        bs = min(self.cfg.disc_batch, n)
        sums, count = {}, 0
        for _ in range(self.cfg.disc_epochs):
            perm = torch.randperm(n)
            for i in range(0, n - bs + 1, bs):
                idx = perm[i:i + bs]
                x_ref = torch.from_numpy(self.motions.sample_pairs(self.rng, bs)).float()
                loss, stats = disc_loss(self.disc, x_ref, x_agent[idx], z_agent[idx], self.cfg)
                self.disc_optim.zero_grad(set_to_none=True)
                loss.backward()
                if self.grad_sync is not None:
                    self.grad_sync(list(self.disc.parameters()))
                self.disc_optim.step()
                for k, v in stats.items():
                    sums[k] = sums.get(k, 0.0) + v
                count += 1
        return {k: v / max(count, 1) for k, v in sums.items()}

    def update(self) -> dict:
        """One update: collect a rollout, reward it, train D/q on it, then PPO."""
        t0 = time.perf_counter()
        st, self.obs = self.ppo.collect(self.task, self.obs, reward_fn=self.reward)
        t1 = time.perf_counter()
        stats = {"reward": st.rewards.mean().item()}
        with torch.no_grad():
            logit, mu = self.disc(st.extras["disc_obs"].reshape(-1, PAIR_DIM))
            stats["disc_reward"] = nn.functional.softplus(logit).mean().item()
            stats["enc_reward"] = (mu * st.extras["z"].reshape(-1, self.cfg.latent_dim)).sum(-1).mean().item()
        stats.update(self.train_disc(st))
        w, ld = self.cfg.diversity_weight, self.cfg.latent_dim
        aux = (lambda o, pol: diversity_loss(pol, o, ld, w)) if w else None
        stats.update(self.ppo.update(st, aux))
        f = self.ppo.finished
        if f["length"]:
            stats["episode_length"] = float(np.mean(f["length"]))
            stats["episode_return"] = float(np.mean(f["return"]))
        stats["falls"] = st.terminated.float().sum().item()
        n = st.rewards.numel()
        t2 = time.perf_counter()
        stats["collect_samples_per_s"] = n / (t1 - t0)
        stats["update_samples_per_s"] = n / (t2 - t1)
        stats["samples_per_s"] = n / (t2 - t0)
        return stats

    def state_dict(self) -> dict:
        return {"ppo": self.ppo.state_dict(), "disc": self.disc.state_dict(),
                "disc_optim": self.disc_optim.state_dict(), "rng": self.rng.bit_generator.state}

    def load_state_dict(self, sd: dict) -> None:
        self.ppo.load_state_dict(sd["ppo"])
        self.disc.load_state_dict(sd["disc"])
        self.disc_optim.load_state_dict(sd["disc_optim"])
        self.rng.bit_generator.state = sd["rng"]


# ----------------------------------------------------------------------------- frozen policy
class FrozenImitationPolicy(nn.Module):
    """A trained pi(a | s, z) for the levels above (ball control, mixer): raw s and
    a unit z in, PD targets out (mean action, no noise), no gradients."""

    def __init__(self, policy: GaussianPolicy, norm, act_offset, act_scale, latent_dim: int):
        super().__init__()
        self.policy, self.norm, self.latent_dim = policy.eval(), norm.eval(), latent_dim
        self.register_buffer("act_offset", torch.as_tensor(act_offset, dtype=torch.float32))
        self.register_buffer("act_scale", torch.as_tensor(act_scale, dtype=torch.float32))
        self.requires_grad_(False)

    def action(self, s: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """Normalised action mean (the space PPO sampled in)."""
        return self.policy(self.norm(torch.cat([s, z], -1)))

    def forward(self, s: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return self.act_offset + self.act_scale * self.action(s, z)


def load_checkpoint(meta_path):
    """(checkpoint_meta Artifact, .pt blob) of an imitation checkpoint (the .pt is verified)."""
    art = checkpoint_meta.load(meta_path)
    return art, torch.load(checkpoint_meta.verify_weights(art), map_location="cpu", weights_only=False)


def load_policy(meta_path) -> FrozenImitationPolicy:
    """Load an imitation checkpoint (its checkpoint_meta JSON; the .pt is verified)."""
    return policy_from_checkpoint(*load_checkpoint(meta_path))


def policy_from_checkpoint(art, blob) -> FrozenImitationPolicy:
    """The FrozenImitationPolicy of a loaded checkpoint (load_checkpoint)."""
    m = art.meta
    net = m["config"]["imitation"].get("net", {})
    policy = GaussianPolicy(m["obs_dim"], m["action_dim"], tuple(m["network"]["hidden"]),
                            net.get("policy_variance", 0.0025))
    sd = blob["trainer"]["ppo"]
    policy.load_state_dict(sd["policy"])
    norm = RunningNorm(sd["norm"]["mean"].numel())
    norm.load_state_dict(sd["norm"])
    return FrozenImitationPolicy(policy, norm, blob["act_offset"], blob["act_scale"], m["latent_dim"])
