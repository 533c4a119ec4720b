"""slam3d."""
