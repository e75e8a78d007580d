"""Stand-in for torchvision in the LeRobot compatibility check only (never on the package path).

LeRobot 0.4.4 imports torchvision at module level in ``lerobot.datasets.video_utils``, but
uses it only to decode video features. No torchvision build for the CPU torch 2.13.0 this
project pins exists on PyPI (PyPI's wheels need a CUDA torch), and our datasets hold no
video. Any use of this module raises, so the check cannot pass by touching it.
"""

__version__ = "0.0.0+standin"


class StandInUsed(AttributeError):
    """Raised on any use; an AttributeError, so ``from torchvision import transforms`` finds the submodule."""


def __getattr__(name: str):
    raise StandInUsed(f"torchvision.{name} used by the LeRobot check: the stand-in has no {name}")
