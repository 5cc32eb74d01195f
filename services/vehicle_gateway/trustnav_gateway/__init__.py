"""Vehicle gateway: MAVLink to ArduPilot, and the safety supervisor that guards every setpoint."""
