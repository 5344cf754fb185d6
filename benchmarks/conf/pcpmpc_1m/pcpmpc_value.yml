# The value-guided PCPMPC to 1M env steps on HalfCheetah-v5 (the best configuration at 100k: 2,944.3 +- 233.0 over 3
# seeds, against the plain PCPMPC's 586), for `python -m sb3_mbrl.compare --algos pcpmpc_value --conf-dir
# benchmarks/conf/pcpmpc_1m`: hyperparams/pcpmpc_value.yml's entry with the long-run fit schedule of pcpmpc.yml here,
# fit_schedule 'per_step' (0.5 gradient steps per new transition) instead of 10 epochs over D at every fit.
# Everything else is pcpmpc_value.yml's: R, H, the planner, TD3's value and its updates, actor regularization.

HalfCheetah-v5:
  policy: 'MlpPolicy'
  n_timesteps: !!float 1e6
  n_envs: 4
  plan_range: 5
  horizon: 10
  planner: 'icem'
  n_candidates: 59
  policy_kwargs: "dict(planner_kwargs=dict(noise_beta=0.25))"
  terminal_value: 'td3'
  value_kwargs:
    gamma: 0.99
  value_learning_starts: 5000
  value_updates_per_step: 1.0
  actor_regularization: 10.0
  fit_schedule: 'per_step'
