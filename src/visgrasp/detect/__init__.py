"""visgrasp.detect."""
