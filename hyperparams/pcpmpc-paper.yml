# The paper's settings ("Understanding the asymptotic performance of model-based RL methods", 2.3-2.4, 3.3):
# 9 hidden layers of 1000 SELU units, N=50 candidates, K=5 elites, 3 CEM rounds, M=100 episodes between fits,
# 10 epochs of AMSGrad, raw-state targets; Swimmer R=50, H=100; HalfCheetah R=5, H=20; planning in float32.
# The paper trains for ~64k episodes; n_timesteps here is a CPU-sized budget, override it with -n.

Swimmer-v5: &paper
  policy: 'MlpPolicy'
  n_timesteps: !!float 1e6
  n_envs: 4
  plan_range: 50
  horizon: 100
  planner: 'cem'
  n_candidates: 50
  n_elites: 5
  cem_iterations: 3
  candidate_std: 0.2
  episodes_per_iteration: 100
  n_epochs: 10
  fit_schedule: 'epochs'
  planning_dtype: 'float32'
  predict_delta: false
  policy_kwargs: "dict(net_arch=[1000] * 9, activation_fn=nn.SELU, optimizer_kwargs=dict(amsgrad=True))"

HalfCheetah-v5:
  <<: *paper
  plan_range: 5
  horizon: 20
