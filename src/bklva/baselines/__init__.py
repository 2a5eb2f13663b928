"""The paper's baselines: Random and three foundation-model planners, in one episode loop."""
