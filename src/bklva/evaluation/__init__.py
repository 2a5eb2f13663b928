"""bklva.evaluation."""
