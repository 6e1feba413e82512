"""Actuators behind the torque command (docs/actuators.md): the ExoStride MCU, moteus, AK MIT mode."""
