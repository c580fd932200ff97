"""I/O: scenario files in, results out."""
