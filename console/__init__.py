"""The console: watching the instrument and keeping its recordings.

Watching (watch, topics, monitor, ctl, listing) and recordings (record, recover, replay,
plot). Everything here is a Zenoh client of the slave and the masters; it imports neither
``flexbridge.master`` nor ``flexbridge.slave`` and never commands motion but for the
operator's state requests (``flexbridge ctl``). The bridges, the learning side and the
demos are packages of their own above it.
"""
