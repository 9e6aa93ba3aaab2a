"""flexbridge.slave: the instrument's side (state machine, watchdog, Motoron drivers)."""
