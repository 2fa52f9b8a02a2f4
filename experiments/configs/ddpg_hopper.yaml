# DDPG on Hopper: SPEC section 4 table (study hyperparameters), protocol of 1M steps x 5 seeds.
env: hopper
algo: ddpg
batch_size: 64
gamma: 0.995
learning_starts: 1000
learning_rate: 4.6e-4
buffer_size: 2000000
tau: 0.008
noise: gaussian
noise_sigma: 0.1729
t_sim: 30  # unused by DDPG
eval_every: 10000
eval_episodes: 5
total_steps: 1000000
seeds: 5
