"""Issue 9 on CPU: the seed axis of training and the condition axis of robustness grids sharded over 4 virtual
devices (XLA_FLAGS=--xla_force_host_platform_device_count=4) give the numbers of one device, and the state is
really split over the devices.

The device count is fixed when JAX starts, so the sharded programs run in a subprocess (this file run as a
script); it also computes the one-device reference with sharding off (the old code path: plain jit(vmap) on
device 0, the same program a one-device machine runs).

CI budget: one MJX program takes 25-40 s to compile on a 2-core CPU (InvertedPendulum), and this check needs
four (a training chunk and a grid, each sharded and not) plus init. The default test therefore runs the
real Trainer and grid program on a tiny pure-JAX environment (a point mass with termination, wrapped in the
real envs.BatchedEnv: auto-reset, truncation); sharding does not depend on the simulator. The same checks on
InvertedPendulum (a physics grid, whose batched mjx.Model is sharded too) and the full host loop (train_run
with 3 seeds padded to 4, resumed on 2 devices and on 1) are under -m slow.
"""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
DEVICES = 4


def _run_worker(mode: str, out: pathlib.Path, devices: int = DEVICES, timeout: int = 600) -> dict:
    env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={devices}", JAX_PLATFORMS="cpu")
    env.pop("JSNN_SHARDING", None)
    proc = subprocess.run([sys.executable, __file__, mode, str(out)], env=env, cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout)
    assert proc.returncode == 0, f"worker {mode} failed:\n{proc.stdout[-4000:]}\n{proc.stderr[-8000:]}"
    return json.loads((out / "info.json").read_text())


def _npz(path):
    with np.load(path) as d:
        return {k: d[k] for k in d.files}


def _assert_same(a: dict, b: dict, rtol=1e-6, atol=1e-7):
    """Equal up to float rounding. The sharded CPU program is not bitwise the one-device one (XLA picks kernels by
    the per-device batch: a few ulps in a fifth of the elements, session 33); a few training updates carry such a
    difference into a small weight at the ulps of its layer's scale (RMSProp divides by sqrt(v)), so the absolute
    tolerance is also taken relative to each array's largest magnitude. A wrong seed or lane is off by O(1)."""
    assert sorted(a) == sorted(b)
    for k in a:
        scale = float(np.max(np.abs(b[k]))) if np.size(b[k]) and np.issubdtype(np.asarray(b[k]).dtype, np.floating) \
            else 0.0
        np.testing.assert_allclose(a[k], b[k], rtol=rtol, atol=max(atol, rtol * scale), err_msg=k)


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("sharding")
    return out, _run_worker("toy", out)


def test_training_sharded_equals_one_device(quick):
    out, info = quick
    assert info["devices"] == DEVICES
    ref, sharded = _npz(out / "train_ref.npz"), _npz(out / "train_sharded.npz")
    assert len(ref) > 10  # actor and critic leaves, metrics, replay contents
    # training carries the per-device kernels' ulps furthest into the actor (its gradient comes through the critic):
    # 3.3e-6 of the layer's scale on an AMD EPYC (session 40), 1.3e-6 past the 1e-6 default; so the MJX check's 1e-5
    _assert_same(ref, sharded, rtol=1e-5, atol=1e-6)
    # which still tells seeds apart: a swapped or shared seed lane would be off by far more than that
    kernel = ref["actor['TorchDense_1']['Dense_0']['kernel']"]
    assert np.max(np.abs(kernel[0] - kernel[1])) > 1e3 * 1e-5 * np.max(np.abs(kernel))
    assert np.all(np.isfinite(ref["metric/['critic_loss']"]))  # the second chunk learned


def test_training_state_is_sharded(quick):
    _, info = quick
    t = info["train"]
    assert t["ref_devices"] == 1
    assert t["devices"] == DEVICES and not t["fully_replicated"] and t["shard_rows"] == 1
    assert t["all_leaves_sharded"]


def test_grid_sharded_equals_one_device(quick):
    out, info = quick
    ref, sharded = _npz(out / "grid_ref.npz"), _npz(out / "grid_sharded.npz")
    _assert_same(ref, sharded)
    g = info["grid"]
    assert g["conditions"] == 3 and g["ref_chunks"] == 1 and g["sharded_chunks"] == DEVICES  # 3 padded to 4
    assert g["input_devices"] == DEVICES


def test_padding_helpers(quick):
    _, info = quick
    assert info["padding"] == {"padded": [8, 4, 4, 3], "rows_back": 5, "ok": True}


@pytest.mark.slow
def test_mjx_trainer_and_physics_grid_sharded_equal_one_device(tmp_path):
    info = _run_worker("mjx", tmp_path)
    # float32 rounding of another per-device batch (measured: 2.2e-7 abs on the actor after two chunks)
    _assert_same(_npz(tmp_path / "train_ref.npz"), _npz(tmp_path / "train_sharded.npz"), rtol=1e-5, atol=1e-6)
    _assert_same(_npz(tmp_path / "grid_ref.npz"), _npz(tmp_path / "grid_sharded.npz"))
    assert info["train"]["all_leaves_sharded"] and info["grid"]["input_devices"] == DEVICES


@pytest.mark.slow
def test_train_run_sharded_padded_and_resumed(tmp_path):
    """train_run with 3 seeds on 4 devices (padded to 4), then resumed on 2 devices and on 1: every number equals
    the one-device run (with an early phase: its switch of layout runs sharded too)."""
    info = _run_worker("train_run", tmp_path)
    assert info["printed_sharding"]
    assert info["final_equal"] and info["metrics_equal"], info
    info2 = _run_worker("train_run_resume", tmp_path, devices=2)
    assert info2["final_equal"] and info2["metrics_equal"], info2
    info1 = _run_worker("train_run_resume", tmp_path, devices=1)
    assert info1["final_equal"] and info1["metrics_equal"], info1


# ---------------------------------------------------------------------------------------------- the worker
def _tiny_config(**kw):
    from jsnn import config as config_lib

    values = dict(env="inverted_pendulum", algo="ddpg", seeds=4, total_steps=120, eval_every=60, eval_episodes=2,
                  final_eval_episodes=2, learning_starts=40, eval_group=2, episode_length=20, batch_size=16,
                  buffer_size=1000, actor_hidden=[16, 16], critic_hidden=[16, 16], envs_per_seed=2,
                  noise="gaussian", noise_sigma=0.1, learning_rate=1e-3, gamma=0.99, tau=0.01)
    values.update(kw)
    return config_lib.from_dict(values)


def _flat(prefix, tree) -> dict:
    import jax

    leaves = jax.tree_util.tree_leaves_with_path(tree)
    return {f"{prefix}{jax.tree_util.keystr(p)}": np.asarray(x) for p, x in leaves}


class ToyEnv:
    """A point mass on a line (brax State, pure JAX: compiles in about a second): obs (x, v, 1, x v), one action
    (force), reward 1 - x^2 - 0.01 a^2, terminated once |x| > 1.5. Physics ``model`` arguments are ignored."""

    observation_size = 4
    action_size = 1
    dt = 0.05
    backend = "toy"

    def _obs(self, q):
        return jnp.stack([q[0], q[1], jnp.ones(()), q[0] * q[1]]).astype(jnp.float32)

    def reset(self, rng, model=None):
        from brax.envs.base import State

        q = jax.random.uniform(rng, (2,), minval=-0.5, maxval=0.5)
        zero = jnp.zeros((), jnp.float32)
        return State(pipeline_state=q, obs=self._obs(q), reward=zero, done=zero, metrics={}, info={})

    def step(self, state, action, model=None):
        q = state.pipeline_state
        a = jnp.clip(action[0], -1.0, 1.0)
        v = q[1] + self.dt * (a + 0.5 * q[0])
        q = jnp.stack([q[0] + self.dt * v, v])
        reward = (1.0 - q[0] ** 2 - 0.01 * a ** 2).astype(jnp.float32)
        done = (jnp.abs(q[0]) > 1.5).astype(jnp.float32)
        return state.replace(pipeline_state=q, obs=self._obs(q), reward=reward, done=done)


def _worker_quick(out: pathlib.Path, toy: bool) -> dict:
    import jax
    import jax.numpy as jnp

    import envs
    from jsnn import robustness as rb
    from jsnn import sharding
    from jsnn.agents import make_agent
    from jsnn.run import make_env
    from jsnn.train import make_train

    info: dict = {"devices": jax.device_count()}
    mesh = sharding.data_mesh()
    assert mesh is not None and mesh.size == DEVICES

    # ---- training: 4 seeds, two chunks (the second one learns)
    cfg = _tiny_config()
    if toy:
        env = ToyEnv()
        batched = envs.BatchedEnv(env, cfg.envs_per_seed, episode_length=cfg.episode_length)
    else:
        env, batched = make_env(cfg)
    agent = make_agent(cfg, env.action_size, None)
    keys = jax.random.split(jax.random.PRNGKey(7), cfg.seeds)
    results = {}
    for name, m in (("ref", None), ("sharded", mesh)):
        trainer = make_train(cfg, batched, agent, m)
        state = trainer.init_seeds(keys)
        for _ in range(2):
            state, metrics = trainer.chunk_seeds(state, cfg.eval_every // cfg.envs_per_seed)
        leaf = jax.tree_util.tree_leaves(state.actor)[0]
        if m is None:
            info.setdefault("train", {})["ref_devices"] = len(leaf.sharding.device_set)
        else:
            info["train"].update(
                devices=len(leaf.sharding.device_set), fully_replicated=bool(leaf.sharding.is_fully_replicated),
                shard_rows=int(leaf.addressable_shards[0].data.shape[0]),
                all_leaves_sharded=all(sharding.is_sharded(x) for x in jax.tree_util.tree_leaves(state)
                                       if x.size > 0))  # JAX reports empty arrays as replicated
        results[name] = {**_flat("actor", state.actor), **_flat("critic", state.critic),
                         **_flat("replay", state.replay), **_flat("metric/", metrics)}
        np.savez(out / f"train_{name}.npz", **results[name])

    # ---- robustness grid, 3 conditions on 4 devices (padded to 4). Toy: AWGN (stacked noise sharded); MJX: a
    # physics sweep under fixed sensor noise (batched mjx.Model and noise both sharded)
    penv = ToyEnv() if toy else envs.make("inverted_pendulum")
    d = penv.observation_size
    eval_agents = []
    # two agents (lanes of both in one program); FS-DDPG's spiking actor only in the slow MJX run (compile time)
    for i, algo in enumerate(("ddpg", "ddpg" if toy else "fsddpg")):
        acfg = _tiny_config(algo=algo, t_sim=4, critic_state_hidden=16, actor_hidden=[16, 16] if i == 0 else [8])
        ag = make_agent(acfg, penv.action_size, (-np.ones(d), np.ones(d)))
        init = jax.jit(ag.init, static_argnums=1)
        rows = [init(jax.random.PRNGKey(10 * i + s), d)[0] for s in range(2)]
        eval_agents.append(rb.EvalAgent(f"{algo}{i}", ag, jax.tree.map(lambda *x: np.stack(x), *rows), (0, 1)))
    if toy:
        exp = rb.parse_custom("id=tiny-awgn robot=inverted_pendulum kind=awgn indices=0,1 c=0.1,1 episodes=2 "
                              "episode_length=20")
    else:
        exp = rb.parse_custom("id=tiny-mass robot=inverted_pendulum kind=torso_mass c=0.5,2 episodes=2 "
                              "episode_length=20 noise_kind=awgn noise_indices=0,2 noise_c=0.5")
    conds = rb.build_conditions(exp, penv)
    mags = np.full(d, 0.5, np.float32)
    g = {"conditions": len(conds)}
    seen_devices = []
    orig_put = sharding.put_sharded

    def spy(tree, m, axis=0):
        placed = orig_put(tree, m, axis)
        seen_devices.extend(len(x.sharding.device_set) for x in jax.tree_util.tree_leaves(placed))
        return placed

    sharding.put_sharded = spy
    for name, shard in (("ref", False), ("sharded", True)):
        grid = rb.evaluate_grid(penv, eval_agents, conds, mags, episodes=exp.episodes,
                                episode_length=exp.episode_length, seed=3, shard=shard)
        g[f"{name}_chunks"] = grid.num_chunks
        arrays = {}
        for a in grid.agents:
            # not noise_sum / steps_run: they sum over the loop's steps, which end per chunk (chunking-dependent)
            arrays.update({f"{a}/returns": grid.returns[a], f"{a}/lengths": grid.lengths[a]})
        np.savez(out / f"grid_{name}.npz", **arrays)
    sharding.put_sharded = orig_put
    g["input_devices"] = min(seen_devices) if seen_devices else 0
    info["grid"] = g

    # ---- padding helpers
    tree = {"a": np.arange(5.0), "b": jnp.ones((5, 2))}
    n = sharding.padded_size(5, mesh)
    padded = sharding.put_sharded(sharding.pad_leading(tree, n), mesh)
    back = sharding.unpad_leading(padded, 5)
    ok = bool(np.array_equal(back["a"], tree["a"]) and np.array_equal(np.asarray(padded["a"])[5:], [4.0] * 3)
              and sharding.is_sharded(padded["b"]))
    info["padding"] = {"padded": [n, sharding.padded_size(4, mesh), sharding.padded_size(1, mesh),
                                  sharding.padded_size(3, None)], "rows_back": int(back["a"].shape[0]), "ok": ok}
    return info


def _final_and_metrics(run_dir: pathlib.Path):
    import csv

    final = json.loads((run_dir / "final_eval.json").read_text())
    rows = list(csv.DictReader((run_dir / "metrics.csv").open()))
    keys = ("step", "seed", "eval_return_mean", "critic_loss", "actor_loss", "q_mean")
    return final["returns"], [[float(r[k]) for k in keys if k in r] for r in rows]


def _same(a, b) -> bool:
    return bool(np.allclose(np.asarray(a, float), np.asarray(b, float), rtol=1e-6, atol=1e-6, equal_nan=True))


def _worker_train_run(out: pathlib.Path, resume: bool) -> dict:
    import contextlib
    import io

    from jsnn.run import train_run

    cfg = _tiny_config(seeds=3, total_steps=180, early_steps=60, early_envs_per_seed=1)  # adopt, sharded too
    info: dict = {}
    if not resume:
        train_run(cfg, out / "one", progress=False, tensorboard=False, shard=False)
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            train_run(cfg, out / "sharded", progress=False, tensorboard=False)
        info["printed_sharding"] = "padded to 4" in buf.getvalue()
        sys.stdout.write(buf.getvalue())
        train_run(cfg, out / "part", progress=False, tensorboard=False, max_minutes=0.0)  # stops after a chunk
        other = out / "sharded"
    else:  # continue the 4-device partial run on this process's device count
        train_run(cfg, out / "part", progress=False, tensorboard=False, resume=True)
        other = out / "part"
    ref_final, ref_rows = _final_and_metrics(out / "one")
    final, rows = _final_and_metrics(other)
    info["final_equal"] = _same(ref_final, final)
    info["metrics_equal"] = len(ref_rows) == len(rows) and _same(ref_rows, rows)
    return info


def _worker_main(mode: str, out: str) -> None:
    import jax

    jax.config.update("jax_compilation_cache_dir", str(pathlib.Path(out) / "xla-cache"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    out_path = pathlib.Path(out)
    if mode in ("toy", "mjx"):
        info = _worker_quick(out_path, toy=mode == "toy")
    else:
        info = _worker_train_run(out_path, resume=mode == "train_run_resume")
    (out_path / "info.json").write_text(json.dumps(info, indent=2))


if __name__ == "__main__":
    # XLA_FLAGS / JAX_PLATFORMS come from the parent test (they must be set before JAX is imported)
    sys.path.insert(0, str(ROOT))
    import jax
    import jax.numpy as jnp

    _worker_main(sys.argv[1], sys.argv[2])
