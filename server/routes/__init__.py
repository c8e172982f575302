"""The server's routes, one module per area (health, avatars, sessions, render, stream, debug)."""
