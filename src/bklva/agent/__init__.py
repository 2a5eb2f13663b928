"""bklva.agent."""
