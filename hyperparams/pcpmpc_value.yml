# PCPMPC with a learned terminal value (docs: guide/value_guided): `--algo pcpmpc_value` is PCPMPC with these
# entries and its own -optimize search space. The plan's score is its H steps of predicted (discounted) reward plus
# gamma^H min_i Q_i(s~_{t+H}, pi(s~_{t+H})) of Stable-Baselines3's TD3, trained on the real transitions of D; TD3's
# actor proposes one plan among the candidates (and on HalfCheetah keeps the executed action near its own:
# actor_regularization). gamma is the value learner's (value_kwargs).

default:
  policy: 'MlpPolicy'
  n_timesteps: !!float 1e5
  n_envs: 4
  terminal_value: 'td3'

# HalfCheetah's planner of pcpmpc.yml (R=5, iCEM N=59) with a shorter plan: the value sees past it. At 50k env steps
# (seed 0): TD3's value 1,751.2, SAC's 706.8 (SAC H=5: 1,208.3), the planner's own TD value 282.4, no value 932.4.
# Actor-regularized control (each plan's score loses 10 x the mean squared distance of its first action from TD3's
# actor's): at 100k, 3 seeds, 2,944.3 +- 233.0 against 2,699.1 +- 291.9 without it
# (benchmarks/conf/pcpmpc_value_no_arc, the earlier entry); docs: results/value_guided.
HalfCheetah-v5:
  policy: 'MlpPolicy'
  n_timesteps: !!float 1e5
  n_envs: 4
  plan_range: 5
  horizon: 10
  planner: 'icem'
  n_candidates: 59
  policy_kwargs: "dict(planner_kwargs=dict(noise_beta=0.25))"
  terminal_value: 'td3'
  value_kwargs:
    gamma: 0.99
  value_learning_starts: 5000
  value_updates_per_step: 1.0
  actor_regularization: 10.0

# Swimmer's long plan of pcpmpc.yml; TD3 with the zoo's Swimmer settings (gamma 0.9999, 400-300 units) as the value
Swimmer-v5:
  policy: 'MlpPolicy'
  n_timesteps: !!float 2e5
  n_envs: 4
  plan_range: 50
  horizon: 100
  terminal_value: 'td3'
  value_kwargs:
    gamma: 0.9999
    learning_rate: !!float 1e-3
    policy_kwargs:
      net_arch: [400, 300]
  value_learning_starts: 5000
  value_updates_per_step: 1.0
