"""Example lab files (data/examples/): hand-made, read by labrig import."""
