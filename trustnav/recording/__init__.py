"""Recording, replay and live viewing of the bus: MCAP files and Foxglove types."""
