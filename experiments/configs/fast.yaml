# "fast" preset (use with --config): trades update count for batch size. Many environments per seed and
# one large-batch update per vector step, for a good policy quickly rather than the study's protocol.
envs_per_seed: 250
updates_per_vector_step: 25
batch_size: 1024
eval_group: 20
