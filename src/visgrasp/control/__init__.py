"""visgrasp.control."""
