"""visgrasp.material."""
