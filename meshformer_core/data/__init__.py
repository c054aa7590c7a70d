"""Training data of the network: procedural shapes, ground-truth volumes, samples and loading."""
