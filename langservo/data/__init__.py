"""langservo.data."""
