"""flexbridge.common: the contract the master and the slave share.

Messages and their codec, key expressions, Zenoh session building, configuration
loading and the instrument's kinematic models. Nothing here imports
``flexbridge.master`` or ``flexbridge.slave``.
"""

__version__ = "0.1.0"
