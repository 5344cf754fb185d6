# TD3 baselines for the side-by-side comparison with PCPMPC (and the value learner's reference).
# The v5 entries are rl-baselines3-zoo 2.9.2's tuned v4 entries (rl_zoo3/hyperparams/td3.yml, `&mujoco-defaults`),
# re-keyed to v5 unchanged: the zoo has no v5 entries and would silently fall back to its untuned `default`.

default:
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'

# zoo: HalfCheetah-v4 (&mujoco-defaults)
HalfCheetah-v5:
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'
  learning_starts: 10000
  noise_type: 'normal'
  noise_std: 0.1
  train_freq: 1
  gradient_steps: 1
  learning_rate: !!float 1e-3
  batch_size: 256
  policy_kwargs: "dict(net_arch=[400, 300])"

# zoo: Swimmer-v4 ("Tuned": <<: *mujoco-defaults, gamma: 0.9999)
Swimmer-v5:
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'
  learning_starts: 10000
  noise_type: 'normal'
  noise_std: 0.1
  train_freq: 1
  gradient_steps: 1
  learning_rate: !!float 1e-3
  batch_size: 256
  policy_kwargs: "dict(net_arch=[400, 300])"
  gamma: 0.9999
