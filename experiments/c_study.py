"""Does the rotational mobility C matter in the field synthesis? (the paper's future work, §6)

On the demo's true swimmer (shm preset with manufacturing-like mobility errors, see
:func:`helixjax.experiments.demo.true_swimmer`), the three paper paths are followed in closed
loop with

* ``C = I`` — the paper's synthesis (30)–(31), which takes C as the identity (the swimming axis
  is x_B and the steering torque is not shaped by C), with the gain λ* of the identified model;
* ``identified C`` — the model-based synthesis with the model identified from a log;
* ``true C`` — the model-based synthesis with the true swimmer's model.

Writes ``c_study.json``, ``c_study.md`` (table) and ``c_study.png`` (RMS distance per path).

    python -m helixjax.experiments.c_study --model out/demo/model.json --out out/c_study
"""

from __future__ import annotations

import argparse
import json
import math
import os

import numpy as np

__all__ = ["run_c_study"]

VARIANTS = ("C = I (paper)", "identified C", "true C")


def _true_model_file(path, truth, info):
    from helixjax.model_file import model_from_mobility, write_model
    from helixjax.presets import hold_inclination_rad

    mf = model_from_mobility(np.asarray(truth.mobility_ref), reference_viscosity_Pa_s=float(truth.reference_viscosity_Pa_s),
                             magnetic_moment_A_m2=float(np.linalg.norm(truth.moment_body_A_m2)),
                             delta_theta_i_rad=float(hold_inclination_rad(truth, info.operating_frequency_Hz)),
                             operating_frequency_Hz=info.operating_frequency_Hz)
    write_model(path, mf)
    return path


def run_c_study(model_file, out="out/c_study", batch=2, seed=0, paths=None):
    import jax

    jax.config.update("jax_enable_x64", True)
    from helixjax.control import follow as F

    from helixjax.control import scenarios as S
    from .demo import true_swimmer

    os.makedirs(out, exist_ok=True)
    truth, info = true_swimmer()
    true_file = _true_model_file(os.path.join(out, "true_model.json"), truth, info)
    plant_fn = lambda p: p._replace(mobility_ref=truth.mobility_ref)  # noqa: E731
    paths = paths or S.PAPER_PATHS
    runs = {"C = I (paper)": dict(synthesis="paper", model_file=model_file),
            "identified C": dict(synthesis="model", model_file=model_file),
            "true C": dict(synthesis="model", model_file=true_file)}
    table = {}
    for v in VARIANTS:
        for p in paths:
            s, _ = F.run_follow(p, batch=batch, seed=seed, write=False, plant_params_fn=plant_fn, **runs[v])
            table[(v, p)] = s
            print(f"[c_study] {v:14s} {p:8s} RMS d_y {1e3 * s['rms_d_y_m']:.3f} mm, d_z {1e3 * s['rms_d_z_m']:.3f} mm", flush=True)
    res = {f"{v} | {p}": {k: s[k] for k in s if k.startswith(("rms_", "sd_", "measured_rms_"))} for (v, p), s in table.items()}
    with open(os.path.join(out, "c_study.json"), "w") as f:
        json.dump(res, f, indent=2)
    lines = ["| synthesis | path | RMS d_y (mm) | RMS d_z (mm) | RMS θde (rad) | RMS θie (rad) |", "|---|---|---|---|---|---|"]
    for (v, p), s in table.items():
        lines.append(f"| {v} | {p} | {1e3 * s['rms_d_y_m']:.3f} | {1e3 * s['rms_d_z_m']:.3f} | "
                     f"{s['rms_theta_de_rad']:.3f} | {s['rms_theta_ie_rad']:.3f} |")
    with open(os.path.join(out, "c_study.md"), "w") as f:
        f.write("\n".join(lines) + "\n")
    _figure(os.path.join(out, "c_study.png"), table, paths)
    return table


def _figure(png, table, paths):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    w = 0.25
    x = np.arange(len(paths))
    for i, v in enumerate(VARIANTS):
        vals = [1e3 * math.hypot(table[(v, p)]["rms_d_y_m"], table[(v, p)]["rms_d_z_m"]) for p in paths]
        ax.bar(x + (i - 1) * w, vals, w, label=v)
    ax.set_xticks(x, paths)
    ax.set_yscale("log")
    ax.set_ylabel("steady RMS distance √(d_y² + d_z²) (mm)")
    ax.set_title("Field synthesis with C = I vs identified C vs true C")
    ax.legend()
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True, help="identified model.json (e.g. from `helixjax demo`)")
    ap.add_argument("--out", default="out/c_study")
    ap.add_argument("--batch", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    run_c_study(a.model, a.out, a.batch, a.seed)


if __name__ == "__main__":
    main()
