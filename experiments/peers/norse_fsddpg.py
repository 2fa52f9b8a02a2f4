"""Peer benchmark: one FS-DDPG update written with Norse's LIF cells in PyTorch (the study's own stack).

The same update as `jsnn.train.Trainer.update` (SPEC sections 1-4): a batch of `batch` transitions sampled
uniformly from a replay buffer on the device (filled with random data; the numbers do not matter for the
timing), the TD target of E15 through the target actor and target critic, one critic update (E16), one actor
update against the updated critic (E17), RMSProp with PyTorch's semantics (torch.optim.RMSprop: alpha 0.99,
eps 1e-8, no momentum, not centred) and Polyak averaging of both target networks (E18).

Networks (SPEC section 3), T = `t_sim` steps per presentation, every presentation from zero state:
  encoder: min-max current coding (E7-E9), then Norse's LIFBoxCell driven by the constant current (E10:
           no synaptic filtering; tau_mem_inv 100, v_leak = v_reset 0.3, v_th 1)
  actor  : Linear(2d, 256) -> LIFCell -> Linear(256, 256) -> LIFCell -> Linear(256, n_act) -> LICell;
           action = tanh(mean_t V_t) (E13)
  critic : state branch Linear(2d, 512) -> LIFCell, action branch Linear(n_act, n_act) -> LIFCell on the
           temporal action content, concat -> Linear(512 + n_act, 512) -> LIFCell -> Linear(512, 1) -> LICell;
           Q = mean_t V_t (E14)
LIF cells: LIFParameters(tau_syn_inv 200, tau_mem_inv 100, v_leak 0, v_th 1, v_reset 0, method="super",
alpha=100) (SuperSpike, beta 100, as the study configured it), dt 0.001. Norse 1.1's SuperSpike backward ignores
alpha (it divides by (|x| + 1)^2, i.e. beta 1: tests/test_norse_parity.py); the cost per step is the same.

Norse 1.1's feed-forward LIF step adds the new input to the synaptic current *before* integrating (SPEC's E5
comes last); that shifts the input by one step but does the same work per step, so it does not change the
timing. Every cell gets an explicit zero state (v = 0, i = 0, SPEC section 1) rather than Norse's default,
which starts v at v_leak (0.3 for the encoder) and sets requires_grad on it (a graph break for torch.compile).
Norse's code is only imported and called here.

Two layouts of the time loop:
  "layer": each Linear runs once on all T steps ([T, B, n] @ W), then the cell loops over T (the fast way for
           feed-forward nets, and what jsnn does), and
  "step" : the loop over T runs outside, each step calling Linear then the cell, layer after layer (the way
           Norse's examples and the study's code are written).
The actor update freezes the critic's parameters (requires_grad False) so no critic weight gradients are
computed that would be thrown away: a fair, fast peer.

    python experiments/peers/norse_fsddpg.py                    # GPU if there is one: eager and compiled
    python experiments/peers/norse_fsddpg.py --quick            # CPU smoke run (tiny sizes, eager)
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time
from typing import Any

import torch
from torch import nn

import norse
from norse.torch import LICell, LIFBoxCell, LIFCell, LIFBoxParameters, LIFParameters, LIParameters
from norse.torch.functional.leaky_integrator import LIState
from norse.torch.functional.lif import LIFFeedForwardState
from norse.torch.functional.lif_box import LIFBoxFeedForwardState


@dataclasses.dataclass(frozen=True)
class PeerConfig:
    obs_size: int = 11  # Hopper
    action_size: int = 3
    batch: int = 100
    t_sim: int = 30
    actor_hidden: tuple[int, ...] = (256, 256)
    critic_state_hidden: int = 512
    critic_hidden: int = 512
    lr: float = 4.6e-4  # Hopper FS-DDPG (SPEC section 4)
    gamma: float = 0.995
    tau: float = 0.008
    replay_size: int = 100_000
    layout: str = "layer"  # "layer" or "step", see the module docstring
    dt: float = 0.001


def lif_parameters() -> LIFParameters:
    return LIFParameters(tau_syn_inv=torch.as_tensor(200.0), tau_mem_inv=torch.as_tensor(100.0),
                         v_leak=torch.as_tensor(0.0), v_th=torch.as_tensor(1.0), v_reset=torch.as_tensor(0.0),
                         method="super", alpha=torch.as_tensor(100.0))


def li_parameters() -> LIParameters:
    return LIParameters(tau_syn_inv=torch.as_tensor(200.0), tau_mem_inv=torch.as_tensor(100.0),
                        v_leak=torch.as_tensor(0.0))


class MinMaxEncoder(nn.Module):
    """E7-E10: clip to the bounds, [S, -S] relu, per-channel rescale to [a, b], LIFBoxCell for T steps."""

    def __init__(self, s_min: torch.Tensor, s_max: torch.Tensor, t_sim: int, dt: float, a=0.5, b=13.1):
        super().__init__()
        self.t_sim, self.a, self.b = t_sim, a, b
        self.register_buffer("s_min", s_min)
        self.register_buffer("s_max", s_max)
        lo = torch.relu(torch.cat([s_min, -s_max]))
        hi = torch.relu(torch.cat([s_max, -s_min]))
        self.register_buffer("lo", lo)
        self.register_buffer("span", torch.where(hi > lo, hi - lo, torch.ones_like(hi)))
        self.register_buffer("live", (hi > lo).to(s_min.dtype))
        self.cell = LIFBoxCell(LIFBoxParameters(tau_mem_inv=torch.as_tensor(100.0), v_leak=torch.as_tensor(0.3),
                                                v_th=torch.as_tensor(1.0), v_reset=torch.as_tensor(0.3),
                                                method="super", alpha=torch.as_tensor(100.0)), dt=dt)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:  # [B, d] -> spikes [T, B, 2d]
        s = torch.clamp(obs, self.s_min, self.s_max)
        x = torch.relu(torch.cat([s, -s], dim=-1))
        current = self.a + self.live * (x - self.lo) * (self.b - self.a) / self.span
        state, out = zero_state(self.cell, current), []
        for _ in range(self.t_sim):
            z, state = self.cell(current, state)
            out.append(z)
        return torch.stack(out)


def zero_state(cell: nn.Module, like: torch.Tensor):
    """v = 0, i = 0 for `cell`, shaped like one step of its input (SPEC section 1: every presentation starts from
    zero state). Passed explicitly: Norse's own initial state starts v at v_leak and sets requires_grad on it,
    which also breaks torch.compile's graph."""
    zeros = torch.zeros_like(like)
    if isinstance(cell, LIFCell):
        return LIFFeedForwardState(v=zeros, i=torch.zeros_like(like))
    if isinstance(cell, LICell):
        return LIState(v=zeros, i=torch.zeros_like(like))
    if isinstance(cell, LIFBoxCell):
        return LIFBoxFeedForwardState(v=zeros)
    raise TypeError(f"no zero state for {type(cell).__name__}")


def _run_cell(cell: nn.Module, currents: torch.Tensor) -> torch.Tensor:
    """Loop a Norse cell over the leading T axis of precomputed currents [T, B, n] from zero state."""
    state, out = zero_state(cell, currents[0]), []
    for x_t in currents:
        z, state = cell(x_t, state)
        out.append(z)
    return torch.stack(out)


class SpikingActor(nn.Module):
    def __init__(self, cfg: PeerConfig):
        super().__init__()
        sizes = [2 * cfg.obs_size, *cfg.actor_hidden]
        self.layout = cfg.layout
        self.fcs = nn.ModuleList([nn.Linear(i, o) for i, o in zip(sizes[:-1], sizes[1:])])
        self.lifs = nn.ModuleList([LIFCell(lif_parameters(), dt=cfg.dt) for _ in cfg.actor_hidden])
        self.out = nn.Linear(sizes[-1], cfg.action_size)
        self.li = LICell(li_parameters(), dt=cfg.dt)

    def forward(self, spikes: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """spikes [T, B, 2d] -> (action [B, n_act], temporal action content [T, B, n_act])."""
        if self.layout == "layer":
            x = spikes
            for fc, lif in zip(self.fcs, self.lifs):
                x = _run_cell(lif, fc(x))
            content = _run_cell(self.li, self.out(x))
        else:
            states = [None] * (len(self.lifs) + 1)
            out = []
            for x in spikes:
                for k, (fc, lif) in enumerate(zip(self.fcs, self.lifs)):
                    current = fc(x)
                    x, states[k] = lif(current, states[k] if states[k] is not None else zero_state(lif, current))
                current = self.out(x)
                v, states[-1] = self.li(current, states[-1] if states[-1] is not None else zero_state(self.li, current))
                out.append(v)
            content = torch.stack(out)
        return torch.tanh(content.mean(0)), content


class SpikingCritic(nn.Module):
    def __init__(self, cfg: PeerConfig):
        super().__init__()
        self.layout = cfg.layout
        self.state_fc = nn.Linear(2 * cfg.obs_size, cfg.critic_state_hidden)
        self.action_fc = nn.Linear(cfg.action_size, cfg.action_size)
        self.hidden_fc = nn.Linear(cfg.critic_state_hidden + cfg.action_size, cfg.critic_hidden)
        self.out = nn.Linear(cfg.critic_hidden, 1)
        self.state_lif = LIFCell(lif_parameters(), dt=cfg.dt)
        self.action_lif = LIFCell(lif_parameters(), dt=cfg.dt)
        self.hidden_lif = LIFCell(lif_parameters(), dt=cfg.dt)
        self.li = LICell(li_parameters(), dt=cfg.dt)

    def forward(self, spikes: torch.Tensor, content: torch.Tensor) -> torch.Tensor:
        """spikes [T, B, 2d], content [T, B, n_act] -> Q [B]."""
        if self.layout == "layer":
            s = _run_cell(self.state_lif, self.state_fc(spikes))
            a = _run_cell(self.action_lif, self.action_fc(content))
            h = _run_cell(self.hidden_lif, self.hidden_fc(torch.cat([s, a], dim=-1)))
            v = _run_cell(self.li, self.out(h))
        else:
            ss = sa = sh = so = None
            out = []

            def step(cell, current, state):
                return cell(current, state if state is not None else zero_state(cell, current))

            for x_t, c_t in zip(spikes, content):
                s, ss = step(self.state_lif, self.state_fc(x_t), ss)
                a, sa = step(self.action_lif, self.action_fc(c_t), sa)
                h, sh = step(self.hidden_lif, self.hidden_fc(torch.cat([s, a], dim=-1)), sh)
                v_t, so = step(self.li, self.out(h), so)
                out.append(v_t)
            v = torch.stack(out)
        return v.mean(0)[..., 0]


class FSDDPGPeer:
    """Networks, target copies, optimizers and a device replay buffer of random transitions."""

    def __init__(self, cfg: PeerConfig, device: str | torch.device, seed: int = 0):
        torch.manual_seed(seed)
        self.cfg, self.device = cfg, torch.device(device)
        d, a, t = cfg.obs_size, cfg.action_size, cfg.t_sim
        dev = self.device
        self.encoder = MinMaxEncoder(-torch.ones(d), torch.ones(d), t, cfg.dt).to(dev)
        self.actor, self.critic = SpikingActor(cfg).to(dev), SpikingCritic(cfg).to(dev)
        self.target_actor, self.target_critic = SpikingActor(cfg).to(dev), SpikingCritic(cfg).to(dev)
        self.target_actor.load_state_dict(self.actor.state_dict())
        self.target_critic.load_state_dict(self.critic.state_dict())
        for p in [*self.target_actor.parameters(), *self.target_critic.parameters()]:
            p.requires_grad_(False)
        rms = dict(lr=cfg.lr, alpha=0.99, eps=1e-8, momentum=0.0, centered=False)
        self.actor_opt = torch.optim.RMSprop(self.actor.parameters(), **rms)
        self.critic_opt = torch.optim.RMSprop(self.critic.parameters(), **rms)
        n = cfg.replay_size
        g = torch.Generator(device="cpu").manual_seed(seed)
        self.replay = {
            "obs": torch.randn(n, d, generator=g).to(dev),
            "action": (0.5 * torch.randn(n, t, a, generator=g)).to(dev),  # noisy content [T, n_act] per row
            "reward": torch.randn(n, generator=g).to(dev),
            "next_obs": torch.randn(n, d, generator=g).to(dev),
            "terminated": (torch.rand(n, generator=g) < 0.01).float().to(dev),
        }
        self._params = [list(self.actor.parameters()), list(self.critic.parameters())]
        self._targets = [list(self.target_actor.parameters()), list(self.target_critic.parameters())]
        # the pieces torch.compile may replace (see `compile`)
        self.encode, self.actor_fn, self.critic_fn = self.encoder, self.actor, self.critic
        self.target_actor_fn, self.target_critic_fn = self.target_actor, self.target_critic
        self.critic_opt_step, self.actor_opt_step = self.critic_opt.step, self.actor_opt.step
        self.polyak = self._polyak

    def _polyak(self):
        with torch.no_grad():
            for params, targets in zip(self._params, self._targets):
                torch._foreach_lerp_(targets, params, self.cfg.tau)  # theta' <- theta' + tau (theta - theta')

    def compile(self, mode: str | None = None):
        """torch.compile the networks, the encoder, the optimizer steps and the Polyak update."""
        kw = {} if mode in (None, "default") else {"mode": mode}
        self.encode = torch.compile(self.encoder, **kw)
        self.actor_fn, self.critic_fn = torch.compile(self.actor, **kw), torch.compile(self.critic, **kw)
        self.target_actor_fn = torch.compile(self.target_actor, **kw)
        self.target_critic_fn = torch.compile(self.target_critic, **kw)
        self.critic_opt_step = torch.compile(self.critic_opt.step, **kw)
        self.actor_opt_step = torch.compile(self.actor_opt.step, **kw)
        self.polyak = torch.compile(self._polyak, **kw)
        return self

    def update(self) -> tuple[torch.Tensor, torch.Tensor]:
        """One FS-DDPG update (E15-E18). Returns (critic loss, actor loss) as device tensors (no host sync)."""
        cfg = self.cfg
        idx = torch.randint(0, cfg.replay_size, (cfg.batch,), device=self.device)
        obs, action = self.replay["obs"][idx], self.replay["action"][idx].transpose(0, 1)  # content [T, B, a]
        reward, next_obs, term = self.replay["reward"][idx], self.replay["next_obs"][idx], self.replay["terminated"][idx]
        with torch.no_grad():
            s_next = self.encode(next_obs)
            _, next_content = self.target_actor_fn(s_next)
            target = reward + cfg.gamma * (1.0 - term) * self.target_critic_fn(s_next, next_content)
            s = self.encode(obs)
        critic_loss = torch.mean((self.critic_fn(s, action) - target) ** 2)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt_step()
        for p in self._params[1]:
            p.requires_grad_(False)
        _, content = self.actor_fn(s)
        actor_loss = -torch.mean(self.critic_fn(s, content))
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt_step()
        for p in self._params[1]:
            p.requires_grad_(True)
        self.polyak()
        return critic_loss.detach(), actor_loss.detach()


def _sync(device: torch.device):
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_update(cfg: PeerConfig = PeerConfig(), device: str | None = None, compile_mode: str | None = None,
                warmup: int = 3, repeats: int = 10, inner: int = 5) -> dict[str, Any]:
    """Median ms per update over `repeats` timings of `inner` back-to-back updates, after `warmup` updates
    (the first of which compiles when `compile_mode` is set; its time is `compile_s`)."""
    device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    peer = FSDDPGPeer(cfg, device)
    if compile_mode is not None:
        peer.compile(compile_mode)
    t0 = time.perf_counter()
    peer.update()
    _sync(device)
    first_s = time.perf_counter() - t0
    for _ in range(max(warmup - 1, 0)):
        losses = peer.update()
    _sync(device)
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(inner):
            losses = peer.update()
        _sync(device)
        samples.append((time.perf_counter() - t0) / inner)
    finite = all(torch.isfinite(x).item() for x in losses)
    return {"ms": 1e3 * statistics.median(samples), "compile_s": first_s if compile_mode is not None else None,
            "device": str(device), "finite": finite, "layout": cfg.layout, "compile": compile_mode or "eager"}


def versions() -> str:
    return f"torch {torch.__version__}, norse {getattr(norse, '__version__', '?')}"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="tiny sizes, eager only (CPU check)")
    ap.add_argument("--device", default=None)
    ap.add_argument("--layouts", nargs="+", default=["layer", "step"])
    ap.add_argument("--compile-modes", nargs="*", default=["default"], help="torch.compile modes; none to skip")
    ap.add_argument("--repeats", type=int, default=10)
    args = ap.parse_args(argv)
    cfg = PeerConfig()
    if args.quick:
        cfg = dataclasses.replace(cfg, t_sim=8, actor_hidden=(32, 32), critic_state_hidden=32, critic_hidden=32,
                                  replay_size=1000)
        args.compile_modes, args.repeats = [], 3
        torch.set_num_threads(1)  # shared CPU machines: more threads only contend
    print(f"Norse FS-DDPG update, {versions()}, batch {cfg.batch}, T {cfg.t_sim}")
    print("| layout | mode | ms per update | first call s |\n|---|---|---|---|")
    for layout in args.layouts:
        c = dataclasses.replace(cfg, layout=layout)
        for mode in [None, *args.compile_modes]:
            try:
                r = time_update(c, args.device, mode, repeats=args.repeats)
                print(f"| {layout} | {r['compile']} | {r['ms']:.2f} | {r['compile_s'] or 0:.1f} |", flush=True)
            except Exception as e:  # noqa: BLE001 - a failed torch.compile is a result
                print(f"| {layout} | {mode or 'eager'} | failed: {type(e).__name__} | - |", flush=True)


if __name__ == "__main__":
    main()
