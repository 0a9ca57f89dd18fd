"""The 3-DOF helicopter plant: parameters, model, simulator and plant adapters."""
