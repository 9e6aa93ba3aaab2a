"""Pololu Motoron M2H18v18 motor controllers on I2C: the protocol and the driver."""
