"""The console: monitors, control, recording, plots, replay and the end-to-end demo.

Everything here is a Zenoh client of the slave and the masters; it imports neither
``flexbridge.master`` nor ``flexbridge.slave`` (the demo starts them as processes).
"""
