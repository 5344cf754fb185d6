# PCPMPC with the RNN (predictor="rnn"): the ACP's one-step network (R=1) trained by backpropagation through time over
# the planning horizon (paper 3.5: "identical to ACP but trained via BPTT ... across the entire planning horizon",
# Fig. 7), with a curriculum of sequence lengths from 1 to H over its first 1,000 gradient steps and the gradient's
# norm clipped to 1 (the RNN's defaults, sb3_mbrl.common.recurrent). Everything else is hyperparams/pcpmpc.yml's
# entry for the env. It plans at the ACP's cost; each gradient step costs up to H network applications.

default:
  policy: 'MlpPolicy'
  n_timesteps: !!float 5e4
  n_envs: 4
  predictor: 'rnn'
  plan_range: 1

Swimmer-v5:
  policy: 'MlpPolicy'
  n_timesteps: !!float 2e5
  n_envs: 4
  predictor: 'rnn'
  plan_range: 1
  horizon: 100

HalfCheetah-v5:
  policy: 'MlpPolicy'
  n_timesteps: !!float 1e5
  n_envs: 4
  predictor: 'rnn'
  plan_range: 1
  horizon: 20
  planner: 'icem'
  n_candidates: 59
  policy_kwargs: "dict(planner_kwargs=dict(noise_beta=0.25))"
