"""Compile a belief problem to a classical planning task (K-translation and world-tagged translation)."""
