from sb3_mbrl.pets.pets import PETS
from sb3_mbrl.pets.policies import MlpPolicy

__all__ = ["PETS", "MlpPolicy"]
