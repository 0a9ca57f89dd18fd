"""Remote-lab access: accounts, sign-in tokens, leases and the bus's credentials and access control."""
