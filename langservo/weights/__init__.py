"""langservo.weights: the paper's released weights (OpenAI CLIP ViT-B/16 + the authors' decoder):
where they are cached, how they are fetched (resumable, checksummed), and what is missing offline."""
