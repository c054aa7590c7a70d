"""Data: the network's training data (procedural shapes, ground-truth volumes, samples and
loading) and the simulated faults of a 2D generator's views (faults.py)."""
