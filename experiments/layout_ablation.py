"""Sec. 5.4.1-5.4.2 (Fig. 5.8, 5.11): the four loss variants on imperfect synthetic bedrooms.

All four variants (baseline, weight-only, loss-only, full) train from the same initialisation
and seeds on the same flawed synthetic bedrooms; each then furnishes the validation rooms (room,
doors and windows given, intersection checks on) and the layouts are scored like Fig. 5.11: the
mean ergonomic loss with its 80 % confidence interval, next to the training data's, the category
KL divergence to the training data, intersection and out-of-room rates, and the real-vs-generated
classifier accuracy. The rates of the Fig. 5.2 flaw types are measured in the samples and in the
data by geometric detectors (their agreement with the data's flaw labels is reported as
precision and recall). The four variants share one compiled training step (the variant enters
as traced flags). Writes ``runs/layout_ablation/``: ``results.json``, ``table.md``,
``losses.png`` (Fig. 5.8: cross-entropy and ergonomic loss per epoch) and ``ergonomic.png``
(Fig. 5.11, left).

Every model furnishes the rooms twice with the same keys: with the sampler's checks
(intersections and floor, re-sampling) and without them, which shows what the model itself
learned.

Run: ``python experiments/layout_ablation.py [--preset tiny] [--epochs 6] [--n 640]
[--sigma 1] [--ergonomic-weight 1] [--loss-scale-quantile Q] [--ergonomic-mode candidates
--ergonomic-candidates 8 --ergonomic-tokens 16] [--variants baseline loss_only ...]
[--thesis-variants weight_only ...]``; ``--sigma`` is the width of the Gaussian window of eq. 5.10
in bins (the thesis: 1), ``--ergonomic-weight`` the factor λ on β_E (the thesis: 1),
``--loss-scale-quantile`` divides E(S) by that quantile of the training set's E instead of by 5,
and ``--ergonomic-mode candidates`` replaces eq. 5.10 by the expected E over each token's most
probable values (see ``ergojax.layout.train``). When these differ from the thesis, the variants
run with them are marked ``*`` and ``--thesis-variants`` are run with the thesis' settings besides.
"""

import argparse
import json
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import matplotlib  # noqa: E402
import numpy as np  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from ergojax.layout.data import FLAWS, synthetic_dataset, train_val_split  # noqa: E402
from ergojax.layout.evaluate import ergonomic_summary, evaluate  # noqa: E402
from ergojax.layout.geometry import box_corners, convex_overlap_area, pairwise_overlap  # noqa: E402
from ergojax.layout.model import preset  # noqa: E402
from ergojax.layout.sample import SampleOptions, sample  # noqa: E402
from ergojax.layout.scene import CATEGORY_INDEX, ROLES, Scene  # noqa: E402
from ergojax.layout.tokens import quantizer_from_scenes, sequence_length  # noqa: E402
from ergojax.layout.train import (  # noqa: E402
    VARIANTS,
    TrainConfig,
    add_loss_arguments,
    train,
    trim_slots,
)

N = 16
BEDROOM_FLAWS = FLAWS[:4]  # seat_faces_away needs a sofa: not in bedrooms
_C = CATEGORY_INDEX


def _is(category, names):
    return jnp.isin(category, jnp.asarray([_C[n] for n in names]))


@jax.jit
def _flaws_of(scene: Scene):
    """The four bedroom flaws of Fig. 5.2 in one layout, detected from the geometry.

    * tv_window_glare: a window within 0.5 m of the back of a TV stand or television;
    * no_reading_light: a bed without a lamp within 0.8 m of its headboard's side;
    * desk_intersection: a desk overlapping a bed by more than 10 % of the smaller box;
    * door_blocked: furniture covering more than 25 % of the 0.9 × 0.9 m square in front of a
      door.
    """
    cat, m = scene.category, scene.mask
    cos, sin = jnp.cos(scene.orientation), jnp.sin(scene.orientation)
    back_x, back_y = scene.x - cos * scene.depth / 2, scene.y - sin * scene.depth / 2
    tv = m & _is(cat, ("tv_stand", "television"))
    window = m & (cat == _C["window"])
    gap = jnp.hypot(scene.x[:, None] - back_x[None], scene.y[:, None] - back_y[None])
    glare = jnp.any(window[:, None] & tv[None] & (gap < 0.5))
    bed = m & _is(cat, ("bed", "single_bed", "kids_bed"))
    lamp = m & _is(cat, ("indoor_lamp", "floor_lamp"))
    reach = jnp.hypot(scene.x[None] - back_x[:, None], scene.y[None] - back_y[:, None])
    lit = jnp.any(lamp[None] & (reach < scene.width[:, None] / 2 + 0.8), axis=1)
    dark = jnp.any(bed & ~lit)
    overlap = pairwise_overlap(scene)
    area = scene.width * scene.depth
    smaller = jnp.minimum(area[:, None], area[None])
    desk = m & (cat == _C["desk"])
    hit = jnp.any(desk[:, None] & bed[None] & (overlap > 0.1 * smaller))
    door = m & (cat == _C["door"])
    square = box_corners(
        scene.x + cos * 0.45, scene.y + sin * 0.45, scene.orientation, jnp.full_like(cos, 0.9),
        jnp.full_like(cos, 0.9),
    )  # fmt: skip
    corners = box_corners(scene.x, scene.y, scene.orientation, scene.width, scene.depth)
    covered = jax.vmap(jax.vmap(convex_overlap_area, in_axes=(None, 0)), in_axes=(0, None))(
        square, corners
    )
    furniture = m & jnp.asarray(ROLES.furniture)[cat] & ~jnp.asarray(ROLES.wall)[cat] & (cat != 0)
    blocked = jnp.any(door[:, None] & furniture[None] & (covered > 0.25 * 0.81))
    return jnp.stack([glare, dark, hit, blocked])


def flaw_rates(scenes: Scene) -> dict:
    """Fraction of layouts showing each bedroom flaw (geometric detectors)."""
    flags = np.asarray(jax.vmap(_flaws_of)(scenes))
    return {name: float(flags[:, i].mean()) for i, name in enumerate(BEDROOM_FLAWS)}


def detector_agreement(scenes: Scene, labels) -> dict:
    """Precision and recall of the detectors against the dataset's flaw labels."""
    flags = np.asarray(jax.vmap(_flaws_of)(scenes))
    labels = np.asarray(labels)[:, : len(BEDROOM_FLAWS)]
    out = {}
    for i, name in enumerate(BEDROOM_FLAWS):
        hit = np.sum(flags[:, i] & labels[:, i])
        out[name] = {
            "precision": float(hit / max(flags[:, i].sum(), 1)),
            "recall": float(hit / max(labels[:, i].sum(), 1)),
            "label_rate": float(labels[:, i].mean()),
        }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="tiny")
    parser.add_argument("--n", type=int, default=640, help="synthetic bedrooms (1/8 validation)")
    parser.add_argument("--flaw-rate", type=float, default=0.5)
    parser.add_argument("--epochs", type=int, default=6)
    parser.add_argument("--learning-rate", type=float, default=2e-3)
    add_loss_arguments(parser)
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument(
        "--thesis-variants",
        nargs="*",
        default=[],
        choices=list(VARIANTS),
        help="also run these with sigma 1, weight 1, scale 5",
    )
    parser.add_argument("--samples", type=int, default=2, help="layouts per validation room")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("runs/layout_ablation"))
    args = parser.parse_args()
    out = args.out
    out.mkdir(parents=True, exist_ok=True)

    data = synthetic_dataset("bedroom", args.n, args.flaw_rate, jax.random.key(args.seed),
                             dtype=jnp.float32)  # fmt: skip
    data = trim_slots(data, N)
    train_data, val_data = train_val_split(data, 0.125, jax.random.key(args.seed + 1))
    quantizer = quantizer_from_scenes(train_data.scenes)
    config = preset(args.preset, max_length=sequence_length(N) - 1)
    rooms = jax.tree.map(lambda a: jnp.repeat(a, args.samples, axis=0), val_data.scenes)
    results = {
        "settings": {**vars(args), "out": str(out)},
        "training_data": ergonomic_summary(train_data.scenes),
        "validation_data": ergonomic_summary(val_data.scenes),
        "training_data_flaws": flaw_rates(train_data.scenes),
        "detector_agreement": detector_agreement(train_data.scenes, train_data.flaws),
        "variants": {},
    }
    histories = {}
    common = dict(epochs=args.epochs, warmup_epochs=1, learning_rate=args.learning_rate,
                  seed=args.seed)  # fmt: skip
    options = dict(sigma=args.sigma, ergonomic_weight=args.ergonomic_weight,
                   loss_scale_quantile=args.loss_scale_quantile,
                   ergonomic_mode=args.ergonomic_mode,
                   ergonomic_candidates=args.ergonomic_candidates,
                   ergonomic_tokens=args.ergonomic_tokens)  # fmt: skip
    thesis = (args.sigma, args.ergonomic_weight, args.loss_scale_quantile) == (1.0, 1.0, None)
    thesis = thesis and args.ergonomic_mode != "candidates"
    runs = [(v, TrainConfig(variant=v, **common, ergonomic_mode="linear"))
            for v in args.thesis_variants if not thesis]  # fmt: skip
    runs += [
        (v if thesis or v == "baseline" else f"{v}*", TrainConfig(variant=v, **common, **options))
        for v in args.variants
    ]
    checks = {"checks": SampleOptions(), "no_checks": SampleOptions(check_intersections=False)}
    for name, train_config in runs:
        trained = train(
            train_data.scenes, val_data.scenes, config=config, train_config=train_config,
            room_type="bedroom", quantizer=quantizer, shared_variants=True,
        )  # fmt: skip
        histories[name] = trained.history
        measures = {"history": trained.history}
        for setting, sample_options in checks.items():
            generated = sample(trained.model, rooms.x.shape[0], jax.random.key(7),
                               condition=rooms, options=sample_options)  # fmt: skip
            complete = generated.complete
            scenes = jax.tree.map(lambda a, c=complete: a[c], generated.scenes)
            m = evaluate(scenes, train_data.scenes, jax.random.key(8)).as_dict()
            m["complete_fraction"] = float(jnp.mean(complete))
            m["flaws"] = flaw_rates(scenes)
            measures[setting] = m
            print(name, setting, json.dumps(m), flush=True)
        results["variants"][name] = measures
        (out / "results.json").write_text(json.dumps(results, indent=2))

    (out / "results.json").write_text(json.dumps(results, indent=2))
    _table(results, out)
    _figures(results, histories, out)


def _table(results: dict, out: Path) -> None:
    gt = results["training_data"]["mean"]
    flaw_head = " | ".join(BEDROOM_FLAWS)
    lines = [
        "| source | mean E (80 % CI) | vs training data | category KL | intersections | "
        f"out of room | classifier acc. | {flaw_head} |",
        "|---|---|---|---|---|---|---|" + "---|" * len(BEDROOM_FLAWS),
        f"| training data | {gt:.3f} ({results['training_data']['low']:.3f}-"
        f"{results['training_data']['high']:.3f}) | | | | | | "
        + " | ".join(f"{results['training_data_flaws'][f]:.2f}" for f in BEDROOM_FLAWS)
        + " |",
    ]
    for (name, measures), setting in (
        (item, setting)
        for setting in ("no_checks", "checks")
        for item in results["variants"].items()
    ):
        m = measures[setting]
        e = m["ergonomic"]
        lines.append(
            f"| {name}, {setting.replace('_', ' ')} | "
            f"{e['mean']:.3f} ({e['low']:.3f}-{e['high']:.3f}) | "
            f"{100 * (e['mean'] / gt - 1):+.1f} % | {m['category_kl']:.4f} | "
            f"{m['intersection_rate']:.2f} | {m['out_of_room_rate']:.2f} | "
            f"{m['classifier_accuracy']:.2f} | "
            + " | ".join(f"{m['flaws'][f]:.2f}" for f in BEDROOM_FLAWS)
            + " |"
        )
    agreement = results["detector_agreement"]
    lines.append("")
    lines.append(
        "flaw detectors vs the data's labels (precision / recall): "
        + ", ".join(
            f"{f} {agreement[f]['precision']:.2f} / {agreement[f]['recall']:.2f}"
            for f in BEDROOM_FLAWS
        )
    )
    (out / "table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def _figures(results: dict, histories: dict, out: Path) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for name, history in histories.items():
        epochs = [r["epoch"] for r in history]
        axes[0].plot(epochs, [r["val_ce"] for r in history], label=name)
        axes[1].plot(epochs, [r["val_ergo"] for r in history], label=name)
    axes[0].set(xlabel="epoch", ylabel="validation cross-entropy", title="Fig. 5.8 (CE)")
    axes[1].set(xlabel="epoch", ylabel="validation L_E", title="Fig. 5.8 (ergonomic)")
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(out / "losses.png", dpi=120)
    fig, ax = plt.subplots(figsize=(6, 4))
    names = ["training data", *results["variants"]]
    stats = [results["training_data"]]
    stats += [m["checks"]["ergonomic"] for m in results["variants"].values()]
    means = [s["mean"] for s in stats]
    errors = [[s["mean"] - s["low"] for s in stats], [s["high"] - s["mean"] for s in stats]]
    ax.bar(names, means, yerr=errors, capsize=4, color="0.6")
    ax.set(ylabel="mean ergonomic loss (80 % CI)", title="Fig. 5.11 (left)")
    fig.tight_layout()
    fig.savefig(out / "ergonomic.png", dpi=120)


if __name__ == "__main__":
    main()
