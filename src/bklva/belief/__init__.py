"""bklva.belief."""
