"""Recordings: the MCAP writer, the damage-tolerant reader, export, the recorder service, replay."""
