"""Perceivers: what the agent makes of an observation (detections and predicate answers)."""

from bklva.perception.base import Answer, Detection, Perceiver
from bklva.perception.oracle import NoiseModel, OraclePerceiver

__all__ = ["Answer", "Detection", "NoiseModel", "OraclePerceiver", "Perceiver"]
