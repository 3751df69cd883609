"""The simulated cell: a world apart from the twin, served as a robot on the bus."""
