"""visgrasp.physics."""
