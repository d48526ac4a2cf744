"""Datasets: the 10 Hz Parquet table of driving, its schema and summary, and the raw MCAP log."""
