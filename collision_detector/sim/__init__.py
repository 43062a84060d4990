"""The simulated robot cell: a robot running the seed's motion cycle, with pushes and noise."""
