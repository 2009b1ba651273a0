"""langservo.segmentation."""
