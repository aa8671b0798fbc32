"""Camera video I/O and the frame store (frames CSV, frame shards) the camera-frames stages write."""
