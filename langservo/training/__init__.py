"""langservo.training."""
