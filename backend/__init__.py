"""helilab's backend: control maths, headless runs, the real-time runtime, the bus, recordings, the CLI."""
