"""The ACT model folder (configuration + modeling + run-time policy, LeRobot style)."""
