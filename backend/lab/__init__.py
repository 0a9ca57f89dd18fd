"""A lab of rigs: the lab file, and the processes each host runs for it."""
