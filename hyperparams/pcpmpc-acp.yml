# PCPMPC with the action-conditional predictor (ACP, R=1: f_1 applied H times), the paper's one-step baseline
# (3.1, 3.5, Fig. 7). Everything else is hyperparams/pcpmpc.yml's entry for the env: only plan_range differs, so that
# `python -m sb3_mbrl.compare --algos pcpmpc pcpmpc-acp pcpmpc-rnn ppo` compares the models alone.
# Planning costs H network applications per plan instead of H / R: ~35x the PCP's on Swimmer (R=50, H=100).

default:
  policy: 'MlpPolicy'
  n_timesteps: !!float 5e4
  n_envs: 4
  plan_range: 1

Swimmer-v5:
  policy: 'MlpPolicy'
  n_timesteps: !!float 2e5
  n_envs: 4
  plan_range: 1
  horizon: 100

HalfCheetah-v5:
  policy: 'MlpPolicy'
  n_timesteps: !!float 1e5
  n_envs: 4
  plan_range: 1
  horizon: 20
  planner: 'icem'
  n_candidates: 59
  policy_kwargs: "dict(planner_kwargs=dict(noise_beta=0.25))"
