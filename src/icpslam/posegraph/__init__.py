"""posegraph."""
