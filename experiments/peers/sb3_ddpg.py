"""Peer benchmark: Stable-Baselines3 DDPG on Gymnasium's Hopper-v4 (the study's own training loop).

The study's Hopper DDPG hyperparameters (SPEC section 4): batch 64, gamma 0.995, learning_starts 1000,
learning rate 4.6e-4 (actor and critic), replay 2e6, tau 0.008, exploration N(0, 0.1729), one gradient step
per environment step, actor 256-256 and critic 512-512 (SPEC section 3's SB3 layout), RMSProp with PyTorch's
defaults (alpha 0.99, eps 1e-8). One environment on the CPU (MuJoCo), the updates on `device` (cuda when
available). Times the environment steps after learning starts (every one of them with its update), and,
for reference, the collection-only steps before it (random actions, no updates).

    python experiments/peers/sb3_ddpg.py                     # 1000 warm-up steps, then 3000 timed steps
    python experiments/peers/sb3_ddpg.py --quick             # CPU smoke run
"""

from __future__ import annotations

import argparse
import time
import warnings
from typing import Any

import numpy as np
import torch

import stable_baselines3
from stable_baselines3 import DDPG
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import NormalActionNoise

HOPPER_DDPG = dict(batch_size=64, gamma=0.995, learning_starts=1000, learning_rate=4.6e-4, buffer_size=2_000_000,
                   tau=0.008, noise_sigma=0.1729)


class _Clock(BaseCallback):
    """Time stamps at the first step, at `learning_starts` and at the end."""

    def __init__(self, learning_starts: int):
        super().__init__()
        self.learning_starts = learning_starts
        self.stamps: dict[str, float] = {}

    def _on_training_start(self) -> None:
        self.stamps["start"] = time.perf_counter()

    def _on_step(self) -> bool:
        if self.num_timesteps == self.learning_starts:
            if self.model.device.type == "cuda":
                torch.cuda.synchronize()
            self.stamps["learning"] = time.perf_counter()
        return True

    def _on_training_end(self) -> None:
        if self.model.device.type == "cuda":
            torch.cuda.synchronize()
        self.stamps["end"] = time.perf_counter()


def make_model(env, buffer_size: int = HOPPER_DDPG["buffer_size"],
               learning_starts: int = HOPPER_DDPG["learning_starts"], device: str = "auto", seed: int = 0) -> DDPG:
    """SB3 DDPG with the study's Hopper hyperparameters (HOPPER_DDPG, SPEC sections 3-4) on a Gymnasium env."""
    n_act = env.action_space.shape[0]
    hp = HOPPER_DDPG
    return DDPG(
        "MlpPolicy", env, learning_rate=hp["learning_rate"], buffer_size=buffer_size,
        learning_starts=learning_starts, batch_size=hp["batch_size"], tau=hp["tau"], gamma=hp["gamma"],
        train_freq=1, gradient_steps=1,
        action_noise=NormalActionNoise(np.zeros(n_act), hp["noise_sigma"] * np.ones(n_act)),
        policy_kwargs=dict(net_arch=dict(pi=[256, 256], qf=[512, 512]), optimizer_class=torch.optim.RMSprop,
                           optimizer_kwargs=dict(alpha=0.99, eps=1e-8)),
        device=device, seed=seed, verbose=0,
    )


def measure(env_id: str = "Hopper-v4", steps: int = 3000, learning_starts: int = HOPPER_DDPG["learning_starts"],
            buffer_size: int = HOPPER_DDPG["buffer_size"], device: str = "auto", seed: int = 0) -> dict[str, Any]:
    """Env-steps/s of SB3 DDPG: `steps` steps after `learning_starts` (each with one update), and before it."""
    import gymnasium as gym

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Gymnasium's v4 deprecation notice
        env = gym.make(env_id)
    model = make_model(env, buffer_size, learning_starts, device, seed)
    clock = _Clock(learning_starts)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.learn(total_timesteps=learning_starts + steps, callback=clock, progress_bar=False)
    s = clock.stamps
    env.close()
    return {"sps": steps / (s["end"] - s["learning"]),
            "collect_sps": learning_starts / (s["learning"] - s["start"]) if learning_starts else float("nan"),
            "steps": steps, "learning_starts": learning_starts, "device": str(model.device), "env_id": env_id}


def versions() -> str:
    return f"stable-baselines3 {stable_baselines3.__version__}, torch {torch.__version__}"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env-id", default="Hopper-v4")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--learning-starts", type=int, default=HOPPER_DDPG["learning_starts"])
    ap.add_argument("--device", default="auto")
    ap.add_argument("--quick", action="store_true", help="100 warm-up steps, 200 timed steps, small replay")
    args = ap.parse_args(argv)
    buffer_size = HOPPER_DDPG["buffer_size"]
    if args.quick:
        args.steps, args.learning_starts, buffer_size = 200, 100, 10_000
        torch.set_num_threads(1)  # shared CPU machines: more threads only contend
    r = measure(args.env_id, args.steps, args.learning_starts, buffer_size, args.device)
    print(f"SB3 DDPG {r['env_id']} ({versions()}, device {r['device']}): {r['sps']:,.0f} env-steps/s learning "
          f"({r['steps']} steps), {r['collect_sps']:,.0f} collecting ({r['learning_starts']} steps)")


if __name__ == "__main__":
    main()
