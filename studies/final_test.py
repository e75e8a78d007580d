"""The issue-17 goal cells on the paper preset's TEST protocol, with the dev-chosen recipe.

Paper preset (3 training seeds x 10 test seeds per cell, the five test heights, sudden
drops, dev cells), restricted to the configurations the goals name (S2SM and SM2SM with
N = 5 and 10), plus the robustness rows at policy latency 0, 2 and 5 ms. No choice is made
from these tables.
"""

import sys
import time
from dataclasses import replace

from bilateral_il.experiments.presets import PRESETS
from bilateral_il.experiments.reproduce import reproduce

if __name__ == "__main__":
    out = sys.argv[1]
    p = replace(
        PRESETS["paper"],
        configs=(("s2sm", 5), ("s2sm", 10), ("sm2sm", 5), ("sm2sm", 10)),
        robustness_conditions=("default", "latency2ms", "latency5ms"),
    )
    t0 = time.perf_counter()
    md, html, times = reproduce(out, p, workers=2, robustness=True, video=False)
    print("done in", round(time.perf_counter() - t0), "s", times.seconds, md)
