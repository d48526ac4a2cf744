"""Learned vehicle-dynamics models: one batched, device-agnostic interface for five families.

Every model maps ``f(history [B, H, 11], action [B, 2], surface [B] | None) → delta [B, 6]`` in physical
units (layouts ``HISTORY``, ``ACTION``, ``DELTA`` of :mod:`s2s.core.conventions`); normalisation lives
inside the model as buffers, so a saved model is used as is.
"""
