"""Plant I/O: the interface the loop flies, and its implementations (simulator, Zenoh I/O protocol)."""
