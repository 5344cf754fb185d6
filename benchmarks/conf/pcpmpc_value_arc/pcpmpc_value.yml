# Value-guided PCPMPC with actor-regularized control, for `python -m sb3_mbrl.compare --algos
# "pcpmpc-value-arc10=pcpmpc_value:benchmarks/conf/pcpmpc_value_arc/pcpmpc_value.yml"`: hyperparams/pcpmpc_value.yml's
# HalfCheetah-v5 entry with actor_regularization 10 (each plan's score loses 10 x the mean squared distance of its
# first action from TD3's actor's). In the learning-curve pilot (seed 0) it earned 3,188.4 at 100k against 2,547.1
# without, TD3's actor alone 2,140.0 against -3.5 (docs: results/value_guided).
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
  actor_regularization: 10.0
