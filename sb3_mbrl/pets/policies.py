"""The PETS policy: the MPC policy of ``sb3_mbrl.common.policies`` with the probabilistic ensemble as predictor."""

from sb3_mbrl.common.policies import MPCPolicy

PETSPolicy = MPCPolicy
MlpPolicy = MPCPolicy
