"""``helixjax mobility GEOMETRY.json -o OUT.json``: the 6×6 resistance and mobility of a swimmer.

GEOMETRY.json (SI): ``helix_radius_m``, ``pitch_m``, ``turns`` (or ``axial_length_m``),
``filament_radius_m``, ``handedness``, optional ``head`` = {``sphere_radius_m``,
``centre_x_m``}; or ``sphere_radius_m`` alone (a sphere); ``reference_point_x_m`` (the axis
point the matrices refer to; default 0, the helix's axial midpoint); ``viscosity_Pa_s``
(default 1).  Body frame of DESIGN.md, x along the helix axis.

OUT.json: ``resistance`` ([F; T] = R [v; Ω]) and ``mobility`` (R⁻¹) as 6×6 lists of rows,
``method``, ``discretisation``, ``convergence`` (the same matrix at twice the resolution:
the largest scaled change max |ΔR_ij|/√(R_ii R_jj), the relative spectral norm of the scaled
change, and the change of each diagonal entry),
``smallest_scaled_eigenvalue`` of the mobility (> 0: SPD), ``viscosity_Pa_s``, the wall.

Methods: ``rs`` regularized Stokeslets (:mod:`helixjax.stokes_solver`), ``rft`` Lighthill
resistive-force theory (:mod:`helixjax.rft`: no hydrodynamic interaction, fast).
``--wall-distance-m H --wall-normal x,y,z``: a plane wall at distance H from the reference
point, normal (body frame) pointing from the wall into the fluid (rs only).
"""

from __future__ import annotations

import json
import math

import numpy as np

__all__ = ["register", "compute_mobility", "preset_geometry", "preset_mobility"]


def register(sub) -> None:
    p = sub.add_parser("mobility", help="6×6 resistance/mobility of a helix + head from the Stokes equations (JSON in, JSON out)",
                       description=__doc__, formatter_class=__import__("argparse").RawDescriptionHelpFormatter)
    p.add_argument("geometry", help="GEOMETRY.json (keys above)")
    p.add_argument("-o", "--out", required=True, help="OUT.json to write")
    p.add_argument("--method", default="rs", help="rs (regularized Stokeslets, default) or rft (resistive-force theory)")
    p.add_argument("--wall-distance-m", type=float, default=None, help="distance of the reference point from a plane wall (m)")
    p.add_argument("--wall-normal", default=None, help="wall normal x,y,z in the body frame, from the wall into the fluid")
    p.add_argument("--resolution", type=float, default=1.0, help="multiplier of the default node density (default 1)")
    p.add_argument("--no-convergence", action="store_true", help="skip the twice-resolution check (faster)")
    p.set_defaults(func=_main)


def _rft(geom):
    from . import rft

    g = {k: float(np.asarray(v)) for k, v in geom._asdict().items()}
    hand = "right" if g["chirality"] > 0 else "left"
    M = rft.helix_mobility(g["viscosity_Pa_s"], g["helix_radius_m"], g["pitch_m"], g["turns"], g["filament_radius_m"],
                           g["head_radius_m"], g["head_centre_x_m"], origin_offset_m=g["reference_x_m"], handedness=hand)
    return np.linalg.inv(M), M


def compute_mobility(geometry: dict, method: str = "rs", wall_distance_m=None, wall_normal=None,
                     resolution: float = 1.0, convergence: bool = True) -> dict:
    """The OUT.json content for a GEOMETRY.json dict (module docstring).  Enables float64."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from .stokes_geometry import HEAD_BLOB_PER_SPACING, default_resolution, geometry_from_dict, tube_spacing_m
    from .stokes_solver import METHODS, Wall, check_wall, convergence as conv, resistance, spd_mobility

    if method not in METHODS:
        raise ValueError(f"method must be one of {list(METHODS)}; got {method!r}"
                         + (" (Lighthill SBT was tried and rejected, see docs/hydrodynamics.md)" if method == "sbt" else ""))
    geom = geometry_from_dict(geometry)
    if (wall_distance_m is None) != (wall_normal is None):
        raise ValueError("wall_distance_m and wall_normal go together")
    wall = None
    if wall_distance_m is not None:
        if method != "rs":
            raise ValueError("a wall needs method rs")
        wall = Wall(jnp.asarray(np.asarray(wall_normal, dtype=float) / np.linalg.norm(wall_normal)), jnp.asarray(float(wall_distance_m)))
        check_wall(geom, wall)
    if not (resolution > 0 and math.isfinite(resolution)):
        raise ValueError(f"resolution must be > 0; got {resolution}")
    out = {"format": "helixjax-mobility", "version": 1, "method": method, "viscosity_Pa_s": float(geom.viscosity_Pa_s),
           "reference_point_x_m": float(geom.reference_x_m), "frame": "body (x along the helix axis)",
           "wall": None if wall is None else {"distance_m": float(wall_distance_m), "normal_body": np.asarray(wall.normal_body).tolist()}}
    if method == "rft":
        if float(geom.turns) == 0:
            raise ValueError("method rft needs a helix (a lone sphere is exact with rs)")
        R, M = _rft(geom)
        out["discretisation"] = {"n_quad_per_turn": 32}
        out["convergence"] = {"note": "Gauss-Legendre quadrature of the RFT integral, converged to round-off; the model error is not"}
    else:
        res = default_resolution(geom, resolution)
        R = np.asarray(resistance(geom, res, "rs", wall))
        h = None if res.n_filament == 0 else float(tube_spacing_m(geom, res))
        out["discretisation"] = {"filament": None if res.n_filament == 0 else "tube surface",
                                 "n_filament_rings": res.n_filament, "n_around": res.n_around, "n_cap_nodes": res.n_cap,
                                 "n_filament_nodes": res.n_filament * res.n_around + 2 * res.n_cap, "n_head_nodes": res.n_head,
                                 "filament_spacing_m": h, "filament_blob_m": None if h is None else HEAD_BLOB_PER_SPACING * h}
        if convergence:
            c = conv(geom, "rs", wall, 2.0) if resolution == 1.0 else None
            if c is not None:
                out["convergence"] = {k: c[k] for k in ("refined_resolution", "max_scaled_change", "norm_scaled_change",
                                                        "diagonal_relative_change")}
        s = 1.0 / np.sqrt(np.diag(R))
        M = np.linalg.inv(R * s[:, None] * s[None, :]) * s[:, None] * s[None, :]
        M = 0.5 * (M + M.T)
    out["resistance"] = np.asarray(R).tolist()
    out["mobility"] = np.asarray(M).tolist()
    out["smallest_scaled_eigenvalue"] = spd_mobility(M)
    if out["smallest_scaled_eigenvalue"] <= 0:
        raise ValueError("the computed mobility is not positive definite (refine --resolution)")
    return out


def preset_geometry(name: str, **overrides) -> dict:
    """GEOMETRY.json dict of a preset's swimmer (head in front, matrices about O_G, reference viscosity)."""
    from .presets import preset

    _, info = preset(name, **overrides)
    g = info.geometry
    return {"helix_radius_m": g["helix_radius_m"], "pitch_m": g["pitch_m"], "turns": g["turns"],
            "filament_radius_m": g["filament_radius_m"], "handedness": "right",
            "head": {"sphere_radius_m": g["head_radius_m"], "centre_x_m": g["head_centre_x_m"]},
            "reference_point_x_m": g["origin_x_m"], "viscosity_Pa_s": g["reference_viscosity_Pa_s"]}


def preset_mobility(name: str, resolution: float = 1.0, **overrides):
    """(M_rs, M_rft, relative difference entry by entry) of a preset: the solver's mobility about O_G at
    the preset's reference viscosity, the preset's own RFT mobility, and (M_rft − M_rs)/√(M_rs,ii M_rs,jj).

    Use ``params._replace(mobility_ref=jnp.asarray(M_rs))`` to run a preset with the solver's mobility
    (the presets keep RFT as their default)."""
    from .presets import preset

    params, _ = preset(name, **overrides)
    out = compute_mobility(preset_geometry(name, **overrides), "rs", resolution=resolution, convergence=False)
    Ms = np.asarray(out["mobility"])
    Mr = np.asarray(params.mobility_ref)
    s = np.sqrt(np.diag(Ms))
    return Ms, Mr, (Mr - Ms) / (s[:, None] * s[None, :])


def _main(args) -> int:
    try:
        with open(args.geometry) as f:
            geometry = json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"cannot read {args.geometry}: {e}") from None
    normal = None
    if args.wall_normal is not None:
        try:
            normal = [float(x) for x in args.wall_normal.split(",")]
        except ValueError:
            raise ValueError(f"--wall-normal must be x,y,z; got {args.wall_normal!r}") from None
        if len(normal) != 3:
            raise ValueError(f"--wall-normal must be x,y,z; got {args.wall_normal!r}")
    out = compute_mobility(geometry, args.method, args.wall_distance_m, normal, args.resolution, not args.no_convergence)
    with open(args.out, "w") as f:
        json.dump(out, f, indent=1)
    c = out.get("convergence", {}).get("max_scaled_change")
    print(f"wrote {args.out}: method {out['method']}, convergence (×2 resolution) {c if c is None else f'{c:.3g}'}")
    return 0
