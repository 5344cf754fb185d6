# SAC baselines for the side-by-side comparison with PCPMPC (and the value learner's reference).
# The v5 entries are rl-baselines3-zoo 2.9.2's tuned v4 entries (rl_zoo3/hyperparams/sac.yml, `&mujoco-defaults`),
# re-keyed to v5 unchanged: the zoo has no v5 entries and would silently fall back to its untuned `default`.

default:
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'

# zoo: HalfCheetah-v4 (&mujoco-defaults)
HalfCheetah-v5:
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'
  learning_starts: 10000

# zoo: Swimmer-v4 (<<: *mujoco-defaults, gamma: 0.999)
Swimmer-v5:
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'
  learning_starts: 10000
  gamma: 0.999
