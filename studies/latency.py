"""Dev score of existing checkpoints at policy latencies (dev protocol only)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import harness

from bilateral_il.policies.policy import load_policy

for name in sys.argv[2:]:
    pol = load_policy(harness.OUT / name)
    for lat in [int(x) for x in sys.argv[1].split(",")]:
        d = harness.dev_score(pol, 3, latency_ms=lat)
        print(
            name,
            f"latency {lat} ms",
            " | ".join(f"{c}: {v['strict']}/{v['n']} per {v['period']} amp {v['amp']}" for c, v in d.items()),
            flush=True,
        )
