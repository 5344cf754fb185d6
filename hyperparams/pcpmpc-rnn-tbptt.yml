# The RNN of pcpmpc-rnn.yml with truncated-BPTT epochs (epoch_size="transitions"): an epoch is N / L sequences of L
# steps for D's N training transitions, so that it predicts N steps, each transition a target once on average, as an
# epoch of the ACP does. pcpmpc-rnn.yml's epoch starts a sequence at every transition (N sequences, N x L predicted
# steps): at H=100 its fits cost about 90x these, about 180,000 gradient steps of up to 100 network applications each
# over 200k Swimmer env steps (1.7 s a step on one AVX2 core), where these take about 2,600. Everything else, the
# curriculum (1 -> H over the first 1,000 gradient steps) and the clipping included, is pcpmpc-rnn.yml's entry.

default:
  policy: 'MlpPolicy'
  n_timesteps: !!float 5e4
  n_envs: 4
  predictor: 'rnn'
  plan_range: 1
  policy_kwargs: "dict(predictor_kwargs=dict(epoch_size='transitions'))"

Swimmer-v5:
  policy: 'MlpPolicy'
  n_timesteps: !!float 2e5
  n_envs: 4
  predictor: 'rnn'
  plan_range: 1
  horizon: 100
  policy_kwargs: "dict(predictor_kwargs=dict(epoch_size='transitions'))"

HalfCheetah-v5:
  policy: 'MlpPolicy'
  n_timesteps: !!float 1e5
  n_envs: 4
  predictor: 'rnn'
  plan_range: 1
  horizon: 20
  planner: 'icem'
  n_candidates: 59
  policy_kwargs: "dict(planner_kwargs=dict(noise_beta=0.25), predictor_kwargs=dict(epoch_size='transitions'))"
