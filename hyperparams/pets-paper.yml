# PETS with Chua et al.'s settings ("Deep reinforcement learning in a handful of trials using probabilistic dynamics
# models", 2018, HalfCheetah): 5 probabilistic members of 4 x 200 swish units, bootstrap, TS-inf with 20 particles,
# H=30; CEM with a population of 500, 50 elites, 5 iterations, momentum 0.1, per-step Gaussians of initial std 0.5
# (a quarter of the action range) re-started each step and the mean shifted, written as iCEM without colored noise
# (noise_beta 0), population decay (1) or kept elites (0), which is that CEM (Pinneri et al. 2020; the executed
# action is the best plan's, not the mean's); one env, a fit of 5 epochs of batch 32 after every episode, 1 random
# episode first, 300 episodes, planning in float32. 2,500 plans x 20 particles x 30 steps per env step: far beyond this CPU.

HalfCheetah-v5: &paper
  policy: 'MlpPolicy'
  n_timesteps: !!float 3e5
  n_envs: 1
  horizon: 30
  ensemble_size: 5
  n_particles: 20
  propagation: 'ts_inf'
  planner: 'icem'
  n_candidates: 500
  n_elites: 50
  cem_iterations: 5
  episodes_per_iteration: 1
  n_random_episodes: 1
  n_epochs: 5
  batch_size: 32
  learning_rate: !!float 1e-3
  planning_dtype: 'float32'
  policy_kwargs: "dict(net_arch=[200] * 4, activation_fn=nn.SiLU, planner_kwargs=dict(noise_beta=0.0, population_decay=1.0, keep_elites_fraction=0.0, momentum=0.1, init_std=0.5))"

Swimmer-v5:
  <<: *paper
