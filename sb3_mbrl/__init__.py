import os

from sb3_mbrl.pcpmpc import PCPMPC

with open(os.path.join(os.path.dirname(__file__), "version.txt")) as file_handler:
    __version__ = file_handler.read().strip()

__all__ = ["PCPMPC", "__version__"]
