"""bklva.planners."""
