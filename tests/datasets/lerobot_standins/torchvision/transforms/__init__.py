"""Stand-in for ``torchvision.transforms`` (images only; our datasets have none): any use raises."""

from torchvision import StandInUsed


def __getattr__(name: str):
    raise StandInUsed(f"torchvision.transforms.{name} used by the LeRobot check: the stand-in has none")
