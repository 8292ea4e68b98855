"""Layout synthesis speed of the shipped ``small`` model with and without intersection checks.

The thesis generated 0.6 layouts/s with intersection checks and 37/s without on a P100 GPU.
Here ``--batch`` decoding slots run in parallel in one ``lax.while_loop`` (each at its own
position, re-sampling and restarting alone; a finished slot takes the next layout of the queue;
the batch shrinks four-fold in the tail), the checks are vectorised oriented-box overlap and
floor tests, and nucleus sampling bisects its threshold instead of sorting. Target: at least 50
layouts/s with checks on these CPUs. Medians of ``--repeats`` runs of ``--n`` unconditional
bedrooms after compilation; one JSON line.

Run: ``python benchmarks/layout_sample.py [--n 512] [--batch 128] [--repeats 3]``.
"""

import argparse
import json
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
from _common import machine  # noqa: E402

from ergojax.layout.checkpoint import load_pretrained  # noqa: E402
from ergojax.layout.sample import SampleOptions, sample  # noqa: E402


def _rate(model, n, batch, options, repeats):
    out = sample(model, n, jax.random.key(0), options=options, batch_size=batch)
    jax.block_until_ready(out.tokens)  # compile
    times, complete, resamples = [], [], []
    for i in range(repeats):
        start = time.perf_counter()
        out = sample(model, n, jax.random.key(1 + i), options=options, batch_size=batch)
        jax.block_until_ready(out.tokens)
        times.append(time.perf_counter() - start)
        complete.append(float(np.mean(np.asarray(out.complete))))
        resamples.append(float(np.mean(np.asarray(out.resamples))))
    return n / float(np.median(times)), float(np.mean(complete)), float(np.mean(resamples))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=512)
    parser.add_argument("--batch", type=int, default=128, help="decoding slots")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    model = load_pretrained("bedroom")
    with_checks = _rate(model, args.n, args.batch, SampleOptions(), args.repeats)
    without = _rate(
        model, args.n, args.batch, SampleOptions(check_intersections=False), args.repeats
    )
    print(
        json.dumps(
            {
                "name": "layout_sample",
                "preset": "small",
                "n": args.n,
                "batch": args.batch,
                "layouts_per_s": {"checks": with_checks[0], "no_checks": without[0]},
                "complete_fraction": {"checks": with_checks[1], "no_checks": without[1]},
                "resamples_per_layout": with_checks[2],
                "ratio_no_checks_vs_checks": without[0] / with_checks[0],
                "target_layouts_per_s_with_checks": 50,
                "thesis_layouts_per_s": {"checks": 0.6, "no_checks": 37},
                "machine": machine(),
            }
        )
    )


if __name__ == "__main__":
    main()
