"""The S2M model folder (configuration + modeling, LeRobot style)."""
