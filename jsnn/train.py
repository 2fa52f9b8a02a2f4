"""The jitted learner: `make_train(config, env, agent)` returns pure functions over an explicit `TrainState`.

Everything below is for ONE seed; the host vmaps over seeds (`Trainer.init_seeds`, `Trainer.chunk`), so five
seeds are one program. A chunk is a `lax.scan` of vector steps: `envs_per_seed` environments step together,
their transitions enter replay, then `updates_per_step` updates run (each: one critic update, one actor
update, Polyak averaging; SPEC section 4). With updates_per_step == envs_per_seed this keeps the study's one
update per environment step and its batch size.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
from typing import Any, Callable

import jax
import jax.numpy as jnp
import optax
from flax import struct
from jax.sharding import PartitionSpec as P

from jsnn import losses
from jsnn.agents import Agent
from jsnn.config import ConfigError, TrainConfig, parse_xla_options
from jsnn.exploration import NoiseParams, noise_init, noise_reset, noise_sample
from jsnn.replay import ReplayBuffer, Transition, replay_add, replay_init, replay_sample

Params = Any


@struct.dataclass
class TrainState:
    """The whole state of one seed's training run (a pytree; checkpointed as is)."""

    actor: Params
    critic: Params
    target_actor: Params
    target_critic: Params
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    replay: ReplayBuffer
    env_state: Any  # batched envs.State, [envs_per_seed, ...]
    noise: jax.Array  # exploration noise state [envs_per_seed, n_act]
    key: jax.Array
    steps: jax.Array  # environment steps taken so far (this seed)
    updates: jax.Array  # gradient updates so far


_LEARNED_FIELDS = ("actor", "critic", "target_actor", "target_critic", "actor_opt", "critic_opt", "updates")


@dataclasses.dataclass(frozen=True)
class Trainer:
    """Pure, jit-able pieces of training (per seed) and their seed-vmapped, jitted forms."""

    config: TrainConfig
    env: Any  # batched env (envs.BatchedEnv) with envs_per_seed environments
    agent: Agent
    optimizer: optax.GradientTransformation
    noise_params: NoiseParams
    mesh: Any = None  # jax.sharding.Mesh: shard the seed axis over its devices (jsnn.sharding); None = one device

    # ---- one seed -------------------------------------------------------------------------------
    def init(self, key: jax.Array) -> TrainState:
        k_net, k_env, key = jax.random.split(key, 3)
        actor, critic = self.agent.init(k_net, self.env.observation_size)
        env_state = self.env.reset(k_env)
        example = Transition(
            obs=jnp.zeros((self.env.observation_size,), jnp.float32),
            action=jnp.zeros(self.agent.representation_shape(), jnp.float32),
            reward=jnp.zeros((), jnp.float32),
            next_obs=jnp.zeros((self.env.observation_size,), jnp.float32),
            terminated=jnp.zeros((), jnp.float32),
        )
        return TrainState(
            actor=actor, critic=critic, target_actor=actor, target_critic=critic,
            actor_opt=self.optimizer.init(actor), critic_opt=self.optimizer.init(critic),
            replay=replay_init(self.config.replay_capacity, example), env_state=env_state,
            noise=noise_init(self.config.envs_per_seed, self.agent.action_size), key=key,
            steps=jnp.zeros((), jnp.int32), updates=jnp.zeros((), jnp.int32),
        )

    def adopt(self, state: TrainState) -> TrainState:
        """`state`, trained in another layout (envs_per_seed), continued in this trainer's: parameters, optimiser
        states, replay and counters carry over; the environments are reset (key split from the state's) and the
        exploration noise restarts. Unfinished episodes of the old layout end there; their transitions stay in
        replay. For the switch out of the early phase (TrainConfig.early_config)."""
        key, k_env = jax.random.split(state.key)
        return state.replace(env_state=self.env.reset(k_env), key=key,
                             noise=noise_init(self.config.envs_per_seed, self.agent.action_size))

    def update(self, state: TrainState, key: jax.Array) -> tuple[TrainState, dict[str, jax.Array]]:
        """Sample a batch of `batch_size` transitions from replay, then `update_on_batch`."""
        return self.update_on_batch(state, replay_sample(state.replay, key, self.config.batch_size))

    def update_on_batch(self, state: TrainState, batch: Transition) -> tuple[TrainState, dict[str, jax.Array]]:
        """One critic update (E15, E16), one actor update (E17) against the updated critic, then E18 (the order
        of Stable-Baselines3's DDPG train step). `config.update_schedule` says how the network passes run
        (`losses.GRADIENTS`); the numbers are the same to float rounding."""
        cfg = self.config
        c_loss, c_aux, c_grads, actor_step = losses.GRADIENTS[cfg.update_schedule](
            self.agent, state.actor, state.target_actor, state.critic, state.target_critic, batch, cfg.gamma)
        c_updates, critic_opt = self.optimizer.update(c_grads, state.critic_opt, state.critic)
        critic = optax.apply_updates(state.critic, c_updates)
        a_loss, a_aux, a_grads = actor_step(critic)
        a_updates, actor_opt = self.optimizer.update(a_grads, state.actor_opt, state.actor)
        actor = optax.apply_updates(state.actor, a_updates)
        state = state.replace(
            actor=actor, critic=critic, actor_opt=actor_opt, critic_opt=critic_opt,
            target_actor=losses.polyak(actor, state.target_actor, cfg.tau),
            target_critic=losses.polyak(critic, state.target_critic, cfg.tau),
            updates=state.updates + 1,
        )
        metrics = {"critic_loss": c_loss, "actor_loss": a_loss, **c_aux, **a_aux}
        return state, metrics

    def vector_step(self, state: TrainState) -> tuple[TrainState, dict[str, jax.Array]]:
        """Act in all envs_per_seed environments and store the transitions: uniform random actions in [-1, 1]
        while steps < learning_starts, the policy plus exploration noise afterwards."""
        key, k_act, k_noise = jax.random.split(state.key, 3)
        obs = state.env_state.obs
        n = self.config.envs_per_seed
        warmup = state.steps < self.config.learning_starts
        random_action = jax.random.uniform(k_act, (n, self.agent.action_size), minval=-1.0, maxval=1.0)
        _, rep = self.agent.act(state.actor, obs)
        noise, sample = noise_sample(k_noise, state.noise, self.noise_params)
        policy_action, policy_rep = self.agent.explore(rep, sample)
        action = jnp.where(warmup, random_action, policy_action)
        rep = jnp.where(warmup, self.agent.random_representation(random_action), policy_rep)
        env_state = self.env.step(state.env_state, action)
        info = env_state.info
        transition = Transition(obs=obs, action=rep, reward=env_state.reward, next_obs=info["final_obs"],
                                terminated=env_state.done)
        episode_done = info["episode_done"]
        state = state.replace(
            replay=replay_add(state.replay, transition), env_state=env_state,
            noise=noise_reset(noise, episode_done), key=key, steps=state.steps + n,
        )
        metrics = {
            "episodes": jnp.sum(episode_done),
            "train_return_sum": jnp.sum(episode_done * env_state.metrics["completed_return"]),
        }
        return state, metrics

    def learn(self, state: TrainState) -> tuple[TrainState, dict[str, jax.Array]]:
        """updates_per_step updates (`update`) in a lax.scan, then the layer diagnostics of the updated networks
        on one more replay batch (`losses.layer_diagnostics`; they do not feed the learning). Only the learned
        fields are carried through the loop; replay, environments and noise are read-only there (closed over),
        so the compiled loop holds no second copy of the replay. Its keys come from a split of state.key, which
        advances: no key of `vector_step`'s (fold_in(k, j) is split(k, n)[j] under JAX's partitionable threefry)."""
        key, k_updates, k_probe = jax.random.split(state.key, 3)
        keys = jax.random.split(k_updates, self.config.updates_per_step)
        replay = state.replay

        def one_update(learner: TrainState, key: jax.Array) -> tuple[TrainState, dict[str, jax.Array]]:
            return self.update_on_batch(learner, replay_sample(replay, key, self.config.batch_size))

        learner, metrics = jax.lax.scan(one_update, state.replace(replay=None, env_state=None, noise=None), keys)
        state = state.replace(key=key, **{f: getattr(learner, f) for f in _LEARNED_FIELDS})
        probe = replay_sample(replay, k_probe, self.config.batch_size)
        diagnostics = losses.layer_diagnostics(self.agent, state.actor, state.critic, probe)
        return state, {**jax.tree.map(jnp.mean, metrics), **diagnostics}

    def chunk(self, state: TrainState, num_vector_steps: int,
              start_steps: jax.Array | None = None) -> tuple[TrainState, dict[str, jax.Array]]:
        """`num_vector_steps` vector steps as one lax.scan, each followed by `learn` once the steps taken
        reach learning_starts; before that the updates are skipped (a lax.cond, not computed and dropped).
        `start_steps`: state.steps, passed unbatched when the chunk is vmapped over seeds (every seed has taken
        the same steps), so that the cond stays a branch under vmap (`chunk_seeds`); None: state.steps.
        Returns chunk-averaged metrics; update metrics average over the vector steps that learned (NaN if none
        did)."""
        start_steps = state.steps if start_steps is None else start_steps
        n = self.config.envs_per_seed

        learned_fields = lambda s: {f: getattr(s, f) for f in _LEARNED_FIELDS + ("key",)}  # learn advances key

        def learn(state):  # only the learned fields leave the branch: replay and envs are read there, not copied
            state, metrics = self.learn(state)
            return learned_fields(state), metrics

        def skip(state):  # learn's outputs without its work: the fields as they are, zero metrics (masked below)
            shapes = jax.eval_shape(self.learn, state)[1]
            return learned_fields(state), jax.tree.map(lambda m: jnp.zeros(m.shape, m.dtype), shapes)

        def body(state, i):
            state, step_metrics = self.vector_step(state)
            learning = start_steps + (i + 1) * n > self.config.learning_starts  # = state.steps > learning_starts
            learned, update_metrics = jax.lax.cond(learning, learn, skip, state)
            return state.replace(**learned), {**step_metrics, **update_metrics, "learning": learning}

        state, metrics = jax.lax.scan(body, state, jnp.arange(num_vector_steps))
        learning = metrics.pop("learning")
        episodes = jnp.sum(metrics.pop("episodes"))
        returns = jnp.sum(metrics.pop("train_return_sum"))
        count = jnp.sum(learning)
        out = jax.tree.map(lambda m: jnp.where(count > 0, jnp.sum(m * learning) / jnp.maximum(count, 1), jnp.nan),
                           metrics)
        out["learn_steps"] = count
        out["train_episodes"] = episodes
        out["train_return"] = jnp.where(episodes > 0, returns / jnp.maximum(episodes, 1), jnp.nan)
        return state, out

    # ---- all seeds, jitted ------------------------------------------------------------------------
    def check_cpu_batch(self, seeds: int) -> None:
        """envs.CpuBatchLimitError if `seeds` seeds' environments in one CPU program could deadlock it
        (envs/cpu_batch.py); nothing on other backends."""
        from envs import check_cpu_batch

        check_cpu_batch(self.env, int(seeds) * self.config.envs_per_seed, "training",
                        "train fewer seeds per run (or per device) on the CPU")

    @functools.cached_property
    def init_seeds(self) -> Callable[[jax.Array], TrainState]:
        """keys [S, 2] -> TrainState with a leading seed axis. With a mesh (S a multiple of its size) the state
        is built by the one-device program (the same compiled init) and then placed seed-sharded."""
        init = jax.jit(jax.vmap(self.init))
        if self.mesh is None:
            return init
        from jsnn.sharding import put_sharded

        return lambda keys: put_sharded(init(keys), self.mesh)

    @functools.cached_property
    def adopt_seeds(self) -> Callable[[TrainState], TrainState]:
        """`adopt` for a state with a leading seed axis; its buffers are donated."""
        fn = jax.vmap(self.adopt)
        if self.mesh is not None:
            from jsnn.sharding import AXIS, shard_jit

            return shard_jit(fn, self.mesh, in_specs=(P(AXIS),), out_specs=P(AXIS), donate_argnums=(0,))
        return jax.jit(fn, donate_argnums=(0,))

    @functools.cached_property
    def chunk_seeds(self) -> Callable[..., tuple[TrainState, dict[str, jax.Array]]]:
        """(state [S, ...], num_vector_steps) -> (state, metrics [S]); the state's buffers are donated."""
        def chunk(state, n):
            self.check_cpu_batch(jax.tree.leaves(state)[0].shape[0])  # this program's (device's) seeds
            start_steps = state.steps[0]  # the same for every seed; unbatched, so the warm-up skips the updates
            return jax.vmap(lambda s: self.chunk(s, n, start_steps))(state)

        fn = with_matmul_precision(chunk, self.config.matmul_precision)
        jit_kwargs = dict(static_argnums=(1,), donate_argnums=(0,),
                          compiler_options=self.config.compiler_options() or None)  # config.xla_options
        if self.mesh is not None:  # every device runs the vmapped chunk on its block of seeds
            from jsnn.sharding import AXIS, shard_jit

            return shard_jit(fn, self.mesh, in_specs=(P(AXIS),), out_specs=(P(AXIS), P(AXIS)), **jit_kwargs)
        return jax.jit(fn, **jit_kwargs)


def matmul_precision(precision: str | None):
    """A context under which float32 matmuls are traced at `precision` (config.MATMUL_PRECISIONS); "default" or
    None leaves XLA's choice (TF32 on recent GPUs)."""
    if precision in (None, "default"):
        return contextlib.nullcontext()
    return jax.default_matmul_precision(precision)


def with_matmul_precision(fn: Callable, precision: str | None) -> Callable:
    """`fn` traced under `matmul_precision(precision)` (config.matmul_precision); `fn` itself for "default"."""
    if precision in (None, "default"):
        return fn

    @functools.wraps(fn)
    def wrapped(*args, **kwargs):
        with matmul_precision(precision):
            return fn(*args, **kwargs)

    return wrapped


# FS-DDPG's training chunk on a GPU: XLA's weight gradients without split-K (its pads of the T x B rows and the sum
# of the halves) and without DotMerger (the critic's state branch and the actor's first layer merged, then sliced
# apart): a 5-seed Hopper update 1.389 -> 1.226 ms on an H100 (-11.7 %, the same in either order), HalfCheetah's
# 2.050 -> 1.828 (8 envs) and 1.430 -> 1.249 (80); DDPG's unchanged (BENCHMARKS.md, session 57)
GPU_FSDDPG_XLA_OPTIONS = "xla_gpu_experimental_force_split_k=1,xla_gpu_dot_merger_threshold_mb=0"


def host_xla_options(algo: str) -> str:
    """train.py's default `xla_options` for `algo` on this machine's default backend: GPU_FSDDPG_XLA_OPTIONS for
    FS-DDPG on a GPU, else "" (XLA's defaults)."""
    return GPU_FSDDPG_XLA_OPTIONS if algo == "fsddpg" and jax.default_backend() == "gpu" else ""


def check_compiler_options(config: TrainConfig) -> None:
    """ConfigError naming `xla_options` if this XLA does not know one of its options (found by compiling a
    trivial program with them: milliseconds, where the training chunk's compile would fail after minutes)."""
    refusal = _refusal(config.xla_options)
    if refusal:
        raise ConfigError(f"config field 'xla_options': this XLA refuses {config.xla_options!r}: {refusal}")


@functools.lru_cache(maxsize=8)
def _refusal(xla_options: str) -> str | None:
    """XLA's first line of complaint about compiling with `xla_options` (None: accepted), once per process and
    options (train.py checks them before anything, make_train again for each layout)."""
    options = parse_xla_options(xla_options)
    if not options:
        return None
    try:
        jax.jit(lambda: jnp.zeros(()), compiler_options=options).lower().compile()
    except Exception as e:  # jax.errors.JaxRuntimeError: "No such compile option: ..." or a bad value
        return str(e).splitlines()[0]
    return None


def make_noise_params(config: TrainConfig) -> NoiseParams:
    return NoiseParams(sigma=config.noise_sigma, theta=config.noise_theta, mu=config.noise_mu, dt=config.noise_dt,
                       kind=config.noise)


def make_train(config: TrainConfig, env, agent: Agent, mesh=None) -> Trainer:
    """The learner for `config` on a batched env (envs_per_seed environments) with `agent`; with a device
    `mesh` (jsnn.sharding.data_mesh) the seed axis is sharded over its devices."""
    if getattr(env, "num_envs", config.envs_per_seed) != config.envs_per_seed:
        raise ValueError(f"env has {env.num_envs} environments but config.envs_per_seed={config.envs_per_seed}")
    check_compiler_options(config)
    optimizer = losses.torch_rmsprop(config.learning_rate, config.rmsprop_decay, config.rmsprop_eps)
    return Trainer(config, env, agent, optimizer, make_noise_params(config), mesh)
