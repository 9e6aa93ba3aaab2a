"""flexbridge.common: the contract and the shared runtime, the bottom layer.

The vocabulary (states, commands, fault causes), the payloads and their field checks, key
expressions, errors, the kinematic models, configuration, Zenoh sessions, security,
realtime, systemd, logs, the link's statistics and the flags every command shares. It
imports no other flexbridge package (``make lint`` checks it; docs/architecture.md).
"""

__version__ = "0.1.0"
