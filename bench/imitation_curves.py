"""Learning curves of one imitation policy of a train-skills run, as a PNG.

    python bench/imitation_curves.py RUN [--skill forehand_drive] [--out imitation_curves.png]

Three panels from RUN/imitation/<skill>/summary.yaml and RUN/tb/<skill>/: the joint
tracking error of the DAgger rounds' rollouts (bc_source rollout) and of the PPO
updates' rollouts, with the deterministic evaluations (untrained, warm start, after
PPO) as markers; the episode length of the PPO rollouts; the held-out D_test score
of the three evaluations. Prints the figures it plots (and each evaluation's
tracking reward, where the run's evaluation reported it).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import yaml  # noqa: E402


def scalars(tb_dir: Path, tag: str) -> tuple[np.ndarray, np.ndarray]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    ea = EventAccumulator(str(tb_dir), size_guidance={"scalars": 0})
    ea.Reload()
    if tag not in ea.Tags()["scalars"]:
        return np.zeros(0), np.zeros(0)
    ev = ea.Scalars(tag)
    return np.array([e.step for e in ev]), np.array([e.value for e in ev])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run", type=Path, help="train-skills output folder")
    ap.add_argument("--skill", default="forehand_drive", help="imitation policy (default forehand_drive)")
    ap.add_argument("--out", type=Path, default=Path("imitation_curves.png"), help="PNG to write")
    a = ap.parse_args()
    summary = a.run / "imitation" / a.skill / "summary.yaml"
    if not summary.is_file():
        print(f"{summary}: missing (train the policy first)", file=sys.stderr)
        return 2
    s = yaml.safe_load(summary.read_text())
    before, after = s.get("eval_before") or {}, s.get("eval_after") or {}
    warm = before.get("warm_start") or {}
    dagger = warm.get("dagger") or {}
    rounds = np.array(dagger.get("track_error_rad", []), float)
    u, err = scalars(a.run / "tb" / a.skill, f"{a.skill}/track_error_rad")
    _, length = scalars(a.run / "tb" / a.skill, f"{a.skill}/episode_length")
    evals = [(k, d) for k, d in (("untrained", before), ("warm start", warm), ("after PPO", after)) if "track_error_rad" in d]
    for k, d in evals:
        print(f"{k:11s} track error {d['track_error_rad']:.3f} rad, tracking reward "
              f"{d.get('track_reward', float('nan')):.3f}, D_test {d.get('d_test_score', float('nan')):.4f}, "
              f"falls {d.get('falls_per_s', float('nan')):.4f}/s")
    if rounds.size:
        print("DAgger rounds' rollout track error:", " ".join(f"{v:.3f}" for v in rounds))

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(12, 3.3))
    x0 = -rounds.size   # DAgger rounds before update 0
    if rounds.size:
        ax[0].plot(np.arange(x0, 0), rounds, "s-", color="tab:orange", label="DAgger rounds (rollouts)")
    if u.size:
        ax[0].plot(u, err, "-", color="tab:blue", label="PPO rollouts")
        ax[1].plot(u, length, "-", color="tab:blue")
    for (k, d), x, c in zip(evals, (x0 - 1, -0.5, u.max() if u.size else 1), ("grey", "tab:orange", "tab:green")):
        ax[0].plot([x], [d["track_error_rad"]], "D", color=c, label=f"eval: {k}")
    ax[0].set(xlabel="DAgger round (< 0) / PPO update", ylabel="joint tracking error (rad)", ylim=(0, None))
    ax[0].legend(fontsize=7)
    ax[1].set(xlabel="PPO update", ylabel="episode length (steps)")
    names = [k for k, d in evals if "d_test_score" in d]
    ax[2].bar(names, [d["d_test_score"] for k, d in evals if "d_test_score" in d], color="tab:purple")
    ax[2].set(ylabel="held-out D_test score")
    fig.suptitle(f"imitation {a.skill} ({a.run.name})")
    fig.tight_layout()
    a.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = a.out.with_name(a.out.name + ".tmp.png")
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    tmp.replace(a.out)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
