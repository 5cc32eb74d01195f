"""The simulated warehouse: scenes, sensors that fail like real ones, datasets, and a simulated Copter."""
