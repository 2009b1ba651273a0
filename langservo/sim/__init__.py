"""langservo.sim."""
