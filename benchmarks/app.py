"""The design app's interactive loop: how long a 12 × 12 fit takes once the app is warm.

Issue #10 asks that a fit of a 12 × 12 control mesh updates within 1 s once warm. This drives
`ergojax.app.DesignSession` the way the GUI does: the default body in the "upright" pose, a
12 × 12 flat patch, the default `DesignParameters` (level 3), one cold fit (compilation
included), then "updates": the designer moves a control vertex and presses Fit again. The peer
is the cold fit of the same run, so the ratio says how much of the first press is compilation.
Prints one JSON line of medians in seconds.

Run: ``python benchmarks/app.py [--repeats N]``.
"""

import argparse
import json
import statistics
import time

import jax

jax.config.update("jax_enable_x64", True)  # as the CLI's `ergojax app` does

import numpy as np  # noqa: E402
from _common import machine  # noqa: E402

from ergojax.app import DesignSession  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()

    session = DesignSession()
    session.add_body(pose="upright")
    session.start_flat_patch(12, 12)
    session.reactions(0)  # the support ρ is computed once per pose, not per fit

    start = time.perf_counter()
    session.fit()
    cold = time.perf_counter() - start

    rng = np.random.default_rng(0)
    warm, statuses, steps = [], [], []
    for _ in range(args.repeats):
        session.select([int(rng.integers(session.control_V.shape[0]))])
        session.move_selected([0.0, 0.01, 0.0])
        start = time.perf_counter()
        result = session.fit()
        warm.append(time.perf_counter() - start)
        statuses.append(int(result.status))
        steps.append(len(result.energy) - 1)

    print(
        json.dumps(
            {
                "name": "app",
                "control_vertices": int(session.control_V.shape[0]),
                "levels": session.parameters.levels,
                "iterations": session.parameters.iterations,
                "fine_vertices": int(np.asarray(result.fine_vertices).shape[0]),
                "warm_fit_median_s": statistics.median(warm),
                "warm_fit_s": warm,
                "warm_steps": steps,
                "warm_status": statuses,  # 0: every solve SOLVED (a failed fit is fast)
                "peer_cold_fit_s": cold,
                "ratio_cold_over_warm": cold / statistics.median(warm),
                "target_warm_s": 1.0,
                "machine": machine(),
            }
        )
    )


if __name__ == "__main__":
    main()
