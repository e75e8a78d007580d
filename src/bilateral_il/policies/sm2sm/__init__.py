"""The SM2SM model folder (configuration + modeling, LeRobot style)."""
