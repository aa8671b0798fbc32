"""A dataset's model inputs: windows, normalisation, leak-free splits, batches and image samples."""
