# PCPMPC with the probabilistic ensemble PCP (issue 11), for `python -m sb3_mbrl.compare --conf-dir
# benchmarks/conf/pcpmpc_ensemble_mean`: the HalfCheetah-v5 entry of hyperparams/pcpmpc.yml (R=5, H=20, iCEM N=59,
# noise_beta 0.25) with predictor 'pe_pcp': 5 Gaussian members on bootstrap resamples of D, 5 particles per plan
# (one per member, TS-inf), each particle following its member's mean (sample=False: no draws from the Gaussians).
# The best ensemble configuration (docs: results/ensemble).
# It plans with a compiled network in bfloat16 where the CPU multiplies it in hardware (AMX or AVX-512 BF16: 2.34x
# faster than float32 eager there, bfloat16 eager 1.82x), float32 elsewhere ('auto': on a CPU without them bfloat16
# products are ~25x slower than float32), and fits 0.5 gradient steps per new transition: 939.3 at 100k against
# float32 + epochs 990.1 (means of seeds 0, 1, on AMX), 1.3-1.5x faster end to end (docs: results/planning_speed).
HalfCheetah-v5:
  policy: 'MlpPolicy'
  n_timesteps: !!float 1e5
  n_envs: 4
  plan_range: 5
  horizon: 20
  planner: 'icem'
  n_candidates: 59
  predictor: 'pe_pcp'
  planning_dtype: 'auto'
  compile_planning: True
  fit_schedule: 'per_step'
  policy_kwargs: "dict(planner_kwargs=dict(noise_beta=0.25), predictor_kwargs=dict(ensemble_size=5, n_particles=5, propagation='ts_inf', sample=False))"

# Swimmer-v5's entry of hyperparams/pcpmpc.yml (R=50, H=100, the paper's CEM) with the same ensemble (not run: docs: results/ensemble)
Swimmer-v5:
  policy: 'MlpPolicy'
  n_timesteps: !!float 2e5
  n_envs: 4
  plan_range: 50
  horizon: 100
  predictor: 'pe_pcp'
  policy_kwargs: "dict(predictor_kwargs=dict(ensemble_size=5, n_particles=5, propagation='ts_inf', sample=False))"
