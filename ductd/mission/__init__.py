"""The autonomous mission: scoring, trajectory trace, outputs of a run."""
