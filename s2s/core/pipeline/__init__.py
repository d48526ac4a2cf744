"""Runs of several stages in order: ``s2s reproduce`` (cli → pipeline → stages → concepts)."""
