# Value-guided PCPMPC without actor-regularized control, for `python -m sb3_mbrl.compare --algos
# "pcpmpc-value-no-arc=pcpmpc_value:benchmarks/conf/pcpmpc_value_no_arc/pcpmpc_value.yml"`: the earlier HalfCheetah-v5
# entry of hyperparams/pcpmpc_value.yml, which differs from it only in having no actor_regularization. At 100k env
# steps, 3 seeds: 2,699.1 +- 291.9 (with lambda = 10: 2,944.3 +- 233.0; docs: results/value_guided).
HalfCheetah-v5:
  policy: 'MlpPolicy'
  n_timesteps: !!float 1e5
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
