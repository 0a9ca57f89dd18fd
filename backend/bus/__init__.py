"""The Zenoh bus: key expressions, message codecs and session setup."""
