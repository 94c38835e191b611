"""Batch training of the inner layers, off the fast path."""
