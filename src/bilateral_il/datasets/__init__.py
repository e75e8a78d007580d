"""Demonstration datasets in the LeRobot v3 layout (writer, reader, validation).

>>> from bilateral_il.datasets import DatasetWriter, load_dataset  # doctest: +SKIP
>>> with DatasetWriter("demos") as w:  # doctest: +SKIP
...     w.add_episode(record, meta)
>>> ds = load_dataset("demos")  # doctest: +SKIP
>>> ds.episodes[0].columns["observation.state"].shape  # doctest: +SKIP
(13000, 9)

See docs/datasets.md for the layout and the commit protocol.
"""

from bilateral_il.datasets.lerobot_v3 import CODEBASE_VERSION, DEFAULT_TASK, FPS
from bilateral_il.datasets.reader import Dataset, Episode, is_dataset, load_dataset, read_index
from bilateral_il.datasets.writer import DatasetWriter

__all__ = [
    "CODEBASE_VERSION",
    "DEFAULT_TASK",
    "FPS",
    "Dataset",
    "DatasetWriter",
    "Episode",
    "is_dataset",
    "load_dataset",
    "read_index",
]
