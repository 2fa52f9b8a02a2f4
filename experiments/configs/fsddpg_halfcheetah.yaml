# FS-DDPG on HalfCheetah: SPEC section 4 table (study hyperparameters), protocol of 1M steps x 5 seeds.
env: halfcheetah
algo: fsddpg
batch_size: 100
gamma: 0.99
learning_starts: 10000
learning_rate: 1.0e-3
buffer_size: 1000000
tau: 0.005
noise: ou
noise_sigma: 0.2
noise_theta: 0.15
noise_mu: 0.0
t_sim: 30
eval_every: 10000
eval_episodes: 5
total_steps: 1000000
seeds: 5
# Not in the study's table: initial weights of the spiking networks x3 (PyTorch default x init_gain). At the
# PyTorch default the last hidden LIF layer is silent and the actor gets no gradient (RESULTS.md, diagnosis);
# set init_gain: 1.0 for the literal PyTorch initialisation.
init_gain: 3.0
