"""The helilab web console (viser); it talks to the backend over Zenoh only."""
