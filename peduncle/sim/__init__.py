"""The synthetic greenhouse: RGB-D close-ups of sweet-pepper plants with ground truth."""
