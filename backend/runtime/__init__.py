"""The real-time runtime: the loop, its process and spec, the configuration service."""
