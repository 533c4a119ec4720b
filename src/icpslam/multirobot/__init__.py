"""multirobot (built by later issues)."""
