"""Headless runs of the lab: the pipeline against the simulator, scenarios, sweeps."""
