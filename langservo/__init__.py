"""langservo: language-driven eye-in-hand manipulation.

CLIPU2Net referring image segmentation -> saliency maps -> PCA points and lines -> geometric
constraint errors -> uncalibrated image-based visual servoing (Broyden-updated Jacobian).
"""

__version__ = "0.1.0"
