"""The simulated helicopter: the scalar simulator with the rig's effects, and a batched one for sweeps."""
