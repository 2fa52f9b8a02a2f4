"""jsnn's environments: Gymnasium-v4 MuJoCo robots on MJX (SPEC section 5), sensor noise (E19-E21)
and physics perturbations (E22) for the robustness evaluation (SPEC section 6).

    env = envs.make("hopper")                     # brax Env interface, State.pipeline_state = mjx.Data
    benv = envs.BatchedEnv(env, num_envs=1024)    # vmap, time limit as truncation, fresh auto-reset
    model = envs.make_batched_model(env, [envs.PhysicsVariant(torso_mass=c) for c in grid])
    noisy = envs.apply_sensor_noise(key, obs, envs.SensorNoise.awgn([7], c, 11), M)
"""

from envs.cpu_batch import CpuBatchLimitError, applicable_batch_limit, check_cpu_batch, cpu_batch_limit
from envs.core import DEFAULT_LS_ITERATIONS, DEFAULT_SOLVER_ITERATIONS, MjxEnv, make
from envs.noise import (SensorNoise, apply_sensor_noise, collect_observations, magnitudes,
                        round_down_first_digit, stack_noise)
from envs.perturb import (PhysicsVariant, make_batched_model, model_slice, perturbed_mj_model,
                          stack_models, variant_is_noop, variant_noop_fields, warn_if_noop)
from envs.robots import ROBOTS, RobotSpec, get_spec
from envs.wrappers import BatchedEnv, num_variants

KNOWN_ENVS = tuple(sorted(ROBOTS))

__all__ = [
    "make", "MjxEnv", "ROBOTS", "RobotSpec", "get_spec", "KNOWN_ENVS",
    "DEFAULT_SOLVER_ITERATIONS", "DEFAULT_LS_ITERATIONS",
    "BatchedEnv", "num_variants", "cpu_batch_limit", "applicable_batch_limit", "check_cpu_batch",
    "CpuBatchLimitError",
    "SensorNoise", "apply_sensor_noise", "magnitudes", "round_down_first_digit", "stack_noise",
    "collect_observations",
    "PhysicsVariant", "make_batched_model", "model_slice", "perturbed_mj_model", "stack_models",
    "variant_is_noop", "variant_noop_fields", "warn_if_noop",
]
