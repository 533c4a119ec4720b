"""eval (built by later issues)."""
