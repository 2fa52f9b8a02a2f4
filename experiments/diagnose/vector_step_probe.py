import sys, time; sys.path.insert(0, "."); import jax, jax.numpy as jnp, numpy as np
from jsnn import config as C; from jsnn.agents import make_agent; from jsnn.run import make_env; from jsnn.train import make_train
for algo in sys.argv[1:]:
    cfg = C.load(algo, "hopper", overrides=["envs_per_seed=40"], preset=True)
    env, b = make_env(cfg); n = env.observation_size
    bd = (np.full(n, -1.0, np.float32), np.full(n, 1.0, np.float32)) if algo == "fsddpg" else None
    tr = make_train(cfg, b, make_agent(cfg, env.action_size, bd))
    st = tr.init_seeds(jax.random.split(jax.random.PRNGKey(0), 5))
    f = jax.jit(jax.vmap(lambda s: jax.lax.scan(lambda s, _: (tr.vector_step(s)[0], None), s, None, length=50)[0]))
    t = time.time(); st = f(st); jax.block_until_ready(st.steps); c = time.time() - t
    t = time.time(); st = f(st); jax.block_until_ready(st.steps); print(algo, "vector step ms", (time.time() - t) / 50 * 1e3, "compile", c, flush=True)
