# PPO baselines for the side-by-side comparison with PCPMPC.
# The v5 entries are rl-baselines3-zoo 2.9.2's tuned v4 entries (rl_zoo3/hyperparams/ppo.yml), re-keyed to v5
# unchanged: the zoo has no v5 entries and would silently fall back to its untuned `default`.

default:
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'

# zoo: Swimmer-v4 (<<: *mujoco-defaults, i.e. normalize: true, n_timesteps: 1e6, policy: MlpPolicy)
Swimmer-v5:
  normalize: true
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'
  gamma: 0.9999
  n_envs: 4
  n_steps: 1024
  batch_size: 256
  learning_rate: !!float 6e-4
  gae_lambda: 0.98

# zoo: HalfCheetah-v4 ("Tuned")
HalfCheetah-v5:
  normalize: true
  n_envs: 1
  policy: 'MlpPolicy'
  n_timesteps: !!float 1e6
  batch_size: 64
  n_steps: 512
  gamma: 0.98
  learning_rate: 2.0633e-05
  ent_coef: 0.000401762
  clip_range: 0.1
  n_epochs: 20
  gae_lambda: 0.92
  max_grad_norm: 0.8
  vf_coef: 0.58096
  policy_kwargs: "dict(
                    log_std_init=-2,
                    ortho_init=False,
                    activation_fn=nn.ReLU,
                    net_arch=dict(pi=[256, 256], vf=[256, 256])
                  )"
