"""visgrasp.sim."""
