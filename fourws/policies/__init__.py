"""Trained policies shipped with fourws."""
