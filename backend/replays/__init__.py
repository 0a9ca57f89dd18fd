"""The replay service: a pool of replay slots (``pool``) served on the bus to the lobby (``service``)."""
