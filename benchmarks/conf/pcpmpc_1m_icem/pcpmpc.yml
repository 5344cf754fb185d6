# PCPMPC on Swimmer-v5 to 1M env steps planned by iCEM, for `python -m sb3_mbrl.compare --algos
# "pcpmpc-icem=pcpmpc:benchmarks/conf/pcpmpc_1m_icem/pcpmpc.yml"`: benchmarks/conf/pcpmpc_1m/pcpmpc.yml's Swimmer entry
# (R=50, H=100, per-step fits) with iCEM instead of the paper's CEM, at the same budget of 150 model evaluations per
# step (N=59, as hyperparams/pcpmpc.yml's HalfCheetah entry) and the settings that the learning-curve study named for
# longer runs (noise_beta=2, init_std=1; docs: results/learning_curves).

Swimmer-v5:
  policy: 'MlpPolicy'
  n_timesteps: !!float 1e6
  n_envs: 4
  plan_range: 50
  horizon: 100
  fit_schedule: 'per_step'
  planner: 'icem'
  n_candidates: 59
  policy_kwargs: "dict(planner_kwargs=dict(noise_beta=2.0, init_std=1.0))"
