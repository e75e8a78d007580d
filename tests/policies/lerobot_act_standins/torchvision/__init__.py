"""Stand-in for torchvision under LeRobot 0.4.4's state-only ACT (never on the package path).

LeRobot imports torchvision names at module level all over (``transforms.v2``,
``transforms.functional``, ``models._utils.IntermediateLayerGetter``,
``ops.misc.FrozenBatchNorm2d``, ...), but a policy without image features never uses them:
ACT builds its ResNet backbone only ``if self.config.image_features``. No torchvision build
for this project's CPU torch 2.13.0 exists on PyPI. Here every ``torchvision.*`` submodule
is made on import and every name in it is a class that raises :class:`StandInUsed` when it
is instantiated, called or subclassed-then-instantiated; so a LeRobot run that succeeds with
this stand-in provably never used torchvision (tests/policies/test_lerobot_act.py).
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import sys
import types

__version__ = "0.0.0+standin"
USES: list[str] = []


class StandInUsed(RuntimeError):
    """Raised on any use of a stand-in torchvision name."""


class _Meta(type):
    def __call__(cls, *args, **kwargs):
        USES.append(cls.__qualname__)
        raise StandInUsed(f"torchvision stand-in used: {cls.__qualname__}(...)")

    def __getattr__(cls, name: str):
        if name.startswith("__"):
            raise AttributeError(name)
        USES.append(f"{cls.__qualname__}.{name}")
        raise StandInUsed(f"torchvision stand-in used: {cls.__qualname__}.{name}")


def _standin(qualname: str) -> type:
    return _Meta(qualname.rsplit(".", 1)[-1], (), {"__qualname__": qualname, "__module__": "torchvision"})


class _Module(types.ModuleType):
    def __getattr__(self, name: str):
        if name.startswith("__"):
            raise AttributeError(name)
        full = f"{self.__name__}.{name}"
        if full in sys.modules:
            return sys.modules[full]
        obj = _standin(full)
        setattr(self, name, obj)
        return obj


class _Finder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    def find_spec(self, fullname, path=None, target=None):
        if fullname.startswith("torchvision."):
            return importlib.machinery.ModuleSpec(fullname, self, is_package=True)
        return None

    def create_module(self, spec):
        m = _Module(spec.name)
        m.__path__ = []
        return m

    def exec_module(self, module):
        parent, _, child = module.__name__.rpartition(".")
        setattr(sys.modules[parent], child, module)


sys.meta_path.insert(0, _Finder())
sys.modules[__name__].__class__ = _Module
