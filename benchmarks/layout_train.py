"""Training step time of the layout transformer with and without the ergonomic loss (sec. 5.3.3).

The thesis needed 123 s per epoch with its ergonomic loss versus 13 s without (9.5×) because it
scored the swapped layouts of eq. 5.10 one by one. Here one jitted step scores every predicted
attribute token of the batch in one ``batch_ergonomic_loss`` call. Measured in one run on the
``small`` preset, a batch of 64 synthetic bedrooms padded to 16 objects (float32, the transformer's
dtype): the cross-entropy-only step (``baseline``), the full step scoring all 5 (N - 1) tokens per
layout exactly (``exact``), the full step with the first-order expansion of each swapped layout
around the ground truth (``linear``, one gradient of E per layout), exact scoring of 8 random
tokens per layout (``exact_8``), and the expected E over the 8 most probable values of 16 random
tokens per layout (``candidates_16``, 128 swapped layouts per layout). Medians of ``--repeats``
steps after compilation; one JSON line.

Run: ``python benchmarks/layout_train.py [--repeats N] [--skip-exact]``.
"""

import argparse
import json
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _common import machine  # noqa: E402

from ergojax.layout.data import synthetic_dataset  # noqa: E402
from ergojax.layout.model import init_params, preset  # noqa: E402
from ergojax.layout.tokens import quantizer_from_scenes, sequence_length  # noqa: E402
from ergojax.layout.train import TrainConfig, TrainState, make_optimizer, train_step  # noqa: E402

N = 16


def _step_time(scenes, quantizer, config, train_config, repeats):
    params = init_params(config, jax.random.key(0))
    state = TrainState(params, make_optimizer(train_config, 10).init(params))
    start = time.perf_counter()
    state, metrics = train_step(
        state, scenes, jax.random.key(1), config, train_config, 10, quantizer
    )
    jax.block_until_ready(metrics)
    compile_time = time.perf_counter() - start
    times = []
    for i in range(repeats):
        start = time.perf_counter()
        state, metrics = train_step(
            state, scenes, jax.random.key(2 + i), config, train_config, 10, quantizer
        )
        jax.block_until_ready(metrics)
        times.append(time.perf_counter() - start)
    return float(np.median(times)), compile_time


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--skip-exact", action="store_true", help="leave out the all-token step")
    args = parser.parse_args()
    scenes = synthetic_dataset(
        "bedroom", 64, 0.3, jax.random.key(0), max_objects=N, dtype=jnp.float32
    )
    scenes = scenes.scenes
    quantizer = quantizer_from_scenes(scenes)
    config = preset("small", max_length=sequence_length(N) - 1)
    settings = {
        "baseline": TrainConfig(variant="baseline", epochs=10, warmup_epochs=1),
        "linear": TrainConfig(variant="full", epochs=10, warmup_epochs=1, ergonomic_mode="linear"),
        "exact_8": TrainConfig(variant="full", epochs=10, warmup_epochs=1, ergonomic_tokens=8),
        "candidates_16": TrainConfig(
            variant="full",
            epochs=10,
            warmup_epochs=1,
            ergonomic_mode="candidates",
            ergonomic_tokens=16,
        ),
    }
    if not args.skip_exact:
        settings["exact"] = TrainConfig(variant="full", epochs=10, warmup_epochs=1)
    medians, compiles = {}, {}
    for name, train_config in settings.items():
        medians[name], compiles[name] = _step_time(
            scenes, quantizer, config, train_config, args.repeats
        )
    base = medians["baseline"]
    print(
        json.dumps(
            {
                "name": "layout_train",
                "preset": "small",
                "batch": 64,
                "max_objects": N,
                "step_s": medians,
                "compile_s": compiles,
                "ratio_vs_baseline": {k: v / base for k, v in medians.items() if k != "baseline"},
                "target_ratio": 1.5,
                "thesis_ratio": 123 / 13,
                "machine": machine(),
            }
        )
    )


if __name__ == "__main__":
    main()
