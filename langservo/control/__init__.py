"""langservo.control."""
