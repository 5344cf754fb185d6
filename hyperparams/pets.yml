# PETS for the rl-zoo3 harness (python -m sb3_mbrl.train --algo pets --env ENV), CPU-practical settings.
# Chua et al.'s model (5 Gaussian members of 4 x 200 swish units on bootstrap resamples, TS-inf, H=30), with
# 5 particles per plan instead of 20 and PCPMPC's planner and budget for the env (HalfCheetah: iCEM, N=59,
# noise_beta 0.25, 150 plans scored per step; elsewhere the paper's CEM, N=50, K=5, 3 rounds) instead of Chua et al.'s
# CEM with 2,500 plans per step (pets-paper.yml); 4 envs, a fit of 5 epochs of 256 transitions per
# 4 episodes, as PCPMPC. Planning still costs H=30 model applications per plan, against H / R = 4 for PCPMPC's
# ensemble on HalfCheetah (docs: results/ensemble).

default: &cpu
  policy: 'MlpPolicy'
  n_timesteps: !!float 5e4
  n_envs: 4
  horizon: 30
  ensemble_size: 5
  n_particles: 5
  episodes_per_iteration: 4
  n_random_episodes: 5
  n_epochs: 5
  batch_size: 256

Swimmer-v5:
  <<: *cpu
  n_timesteps: !!float 2e5

HalfCheetah-v5:
  <<: *cpu
  n_timesteps: !!float 1e5
  planner: 'icem'
  n_candidates: 59
  policy_kwargs: "dict(planner_kwargs=dict(noise_beta=0.25))"
