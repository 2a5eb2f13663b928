"""bklva.envs."""
