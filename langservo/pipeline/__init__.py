"""langservo.pipeline."""
