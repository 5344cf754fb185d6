"""The PCPMPC policy: the MPC policy of ``sb3_mbrl.common.policies`` (predictor + planner + objective)."""

from sb3_mbrl.common.policies import MPCPolicy

PCPMPCPolicy = MPCPolicy
MlpPolicy = MPCPolicy
