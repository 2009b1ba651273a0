"""langservo.evaluation."""
