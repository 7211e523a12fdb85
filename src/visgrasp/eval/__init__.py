"""visgrasp.eval."""
