"""Analysis that reproduces the paper from the model: equilibria, modes, stability, orbits."""
