"""uam-offboard: CNGFTSM + RBF control of unmanned aerial manipulators on PX4.

Pure cores (``model``, ``control``, ``mission``, ``study``) and thin adapters
(``sim`` MAVLink endpoint, ``link`` MAVSDK, ``app`` asyncio runner, ``records``).
"""

__version__ = "0.1.0"
