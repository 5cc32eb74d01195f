"""Closed-loop flights in simulated time: `trustnav eval flights`."""
