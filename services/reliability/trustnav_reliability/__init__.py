"""Reliability service: the distilled MiT-B0 student that marks where perception cannot be trusted."""
