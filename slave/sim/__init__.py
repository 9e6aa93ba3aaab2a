"""The simulated bench: hardware emulators that speak the real byte protocols."""
