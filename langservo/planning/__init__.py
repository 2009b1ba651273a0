"""langservo.planning."""
