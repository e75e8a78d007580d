"""The S2SM model folder (configuration + modeling, LeRobot style)."""
