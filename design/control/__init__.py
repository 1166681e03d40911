"""The controllers and their evaluation: bounds, PID synthesis, training, acceptance, the tracker's design and sweeps."""
