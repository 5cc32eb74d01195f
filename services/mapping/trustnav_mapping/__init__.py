"""Mapping service: depth plus reliability into a time-fused two-layer ESDF (hard and soft)."""
