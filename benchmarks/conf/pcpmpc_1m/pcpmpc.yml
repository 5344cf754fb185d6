# PCPMPC to 1M env steps, for `python -m sb3_mbrl.compare --conf-dir benchmarks/conf/pcpmpc_1m`: the Swimmer-v5 and
# HalfCheetah-v5 entries of hyperparams/pcpmpc.yml with the long-run fit schedule, fit_schedule 'per_step' (0.5
# gradient steps per new transition; docs: results/planning_speed). The default schedule (the paper's 10 epochs over
# D at every fit) costs in proportion to |D|: measured on HalfCheetah's PCP, 55.9 s of fitting per 1k env steps at
# |D| = 1M against 3.15 s with per_step, so about 8 h of fits alone over a 1M run (|D| growing to 1M). Everything else is
# pcpmpc.yml's: the planner, R, H, the network, n_envs.

Swimmer-v5:
  policy: 'MlpPolicy'
  n_timesteps: !!float 1e6
  n_envs: 4
  plan_range: 50
  horizon: 100
  fit_schedule: 'per_step'

HalfCheetah-v5:
  policy: 'MlpPolicy'
  n_timesteps: !!float 1e6
  n_envs: 4
  plan_range: 5
  horizon: 20
  planner: 'icem'
  n_candidates: 59
  fit_schedule: 'per_step'
  policy_kwargs: "dict(planner_kwargs=dict(noise_beta=0.25))"
