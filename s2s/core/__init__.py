"""Concepts of s2s, one package each; ``stages`` holds one recipe per CLI stage."""
