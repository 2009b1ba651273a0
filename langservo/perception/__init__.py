"""langservo.perception."""
