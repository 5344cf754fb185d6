from sb3_mbrl.pcpmpc.pcpmpc import PCPMPC
from sb3_mbrl.pcpmpc.policies import MlpPolicy

__all__ = ["PCPMPC", "MlpPolicy"]
