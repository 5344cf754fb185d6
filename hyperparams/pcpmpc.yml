# PCPMPC for the rl-zoo3 harness (python -m sb3_mbrl.train --algo pcpmpc --env ENV).
# CPU-practical settings: the package defaults (R=5, H=30, 3x256 SELU net, the paper's CEM: N=50, K=5, 3 rounds, M=4)
# for any env; Swimmer's long plan (R=50, H=100, the paper's CEM) and HalfCheetah's R=5, H=20 planned by iCEM at the
# paper's budget of 150 model evaluations per step (N=59: 59 + 47 + 37 fresh plans, 2 kept elites per iteration and
# the mean plan), below (docs: guide/planners). The paper's settings (its CEM included) are in pcpmpc-paper.yml.

default:
  policy: 'MlpPolicy'
  n_timesteps: !!float 5e4
  n_envs: 4

# the learning curve (docs: results/learning_curves): 62.9 at 200k env steps (seed 0); sb3_mbrl.compare: 44.5 +- 16.8 (seeds 0-2;
# 53.8 +- 9.7 in an earlier run with the paper's epochs as the fit schedule).
# iCEM (N=59, noise_beta=2, init_std=1) is the better planner with the exact model (179.0 against 151.5, seed 0) but
# with the learned PCP it is behind CEM until 80k env steps (18.0 vs 40.9; the main job at 50k: -2.2 vs 58.9) and
# ahead from 100k (92.1 vs 51.7 at 120k), one seed: Swimmer keeps CEM, which serves the 50k main job.
Swimmer-v5:
  policy: 'MlpPolicy'
  n_timesteps: !!float 2e5
  n_envs: 4
  plan_range: 50
  horizon: 100

# the learning curve (docs: results/learning_curves): 552.2 at 100k env steps, best 804.7 at 50k (seed 0; with the paper's CEM: 383.9,
# best 403.5); sb3_mbrl.compare (with the paper's CEM, before this entry took iCEM): 400.4 +- 29.4 (seeds 0-2)
HalfCheetah-v5:
  policy: 'MlpPolicy'
  n_timesteps: !!float 1e5
  n_envs: 4
  plan_range: 5
  horizon: 20
  planner: 'icem'
  n_candidates: 59
  policy_kwargs: "dict(planner_kwargs=dict(noise_beta=0.25))"
