import os

from sb3_mbrl.pcpmpc import PCPMPC
from sb3_mbrl.pets import PETS

with open(os.path.join(os.path.dirname(__file__), "version.txt")) as file_handler:
    __version__ = file_handler.read().strip()

__all__ = ["PCPMPC", "PETS", "__version__"]
