"""``flexforce linearize``: the linear analysis about the contact state.

Writes ``linear.json`` (operating point, eigenvalues with their
interpretation, the treatments compared, margins of the force loop, the
(Kp, Ki) stability region, the stability maps and the validation against
the nonlinear diagram) and the figures into the output folder.
"""

from __future__ import annotations

import json
import math
import time as clock
from pathlib import Path

import numpy as np

from .cli import finite_float, positive_float, whole_number

__all__ = ["register", "linear_analysis", "FIGURES"]

FIGURES = {
    "force_loop_bode.png": "Bode plot of the force loop broken at dx",
    "force_loop_nyquist.png": "Nyquist plot of the force loop",
    "root_locus_kp.png": "Root locus against Kp (Ki / Kp held)",
    "root_locus_gain.png": "Root locus against the observer gain G",
    "map_kp_ki.png": "Stability map over (Kp, Ki), validation points",
    "map_gain_pole.png": "Stability map over (G, observer pole)",
    "map_lambda_alpha.png": "Stability map over (lambda, alpha)",
    "treatments.png": "Eigenvalues by treatment of the sliding-mode terms",
    "step_response.png": "F_d step: linear model against the diagram",
}
"""File names the command writes and what each shows."""


def register(commands):
    """Add ``linearize`` to the CLI's subcommands."""
    parser = commands.add_parser(
        "linearize", help="linearise the diagram about the contact state: "
                          "eigenvalues, force-loop margins, root loci, "
                          "stability maps, validated by simulation")
    parser.add_argument("scenario", nargs="?", help="scenario TOML file")
    parser.add_argument("--out", help="output folder (default "
                                      "flexforce-out/<scenario>-linear)")
    parser.add_argument("--phase", type=float,
                        help="phase of the circle's point, rad (default: "
                             "the circle's start)")
    parser.add_argument("--time", type=finite_float(strict=False), default=0.0,
                        help="time of the operating point, s (default 0; "
                             "from plant.payload_time on, the payload is "
                             "in the model)")
    parser.add_argument("--treatment", choices=("layer", "describing"),
                        default=None,
                        help="linearisation of the sliding-mode terms "
                             "(default: layer; describing for the plain "
                             "sign)")
    parser.add_argument("--amplitude", type=positive_float,
                        help="amplitude A of S for the describing-function "
                             "gains (default for describing: the boundary "
                             "layer, fuzzy_phi_s or stc_phi)")
    parser.add_argument("--grid", type=whole_number(2), default=10,
                        help="points per axis of the relinearised maps, "
                             ">= 2 for a contour (default 10; the (Kp, Ki) "
                             "map uses 4x)")
    parser.add_argument("--no-validate", action="store_true",
                        help="skip the nonlinear simulations")
    parser.add_argument("--engine", default="auto",
                        choices=("auto", "compiled", "python-control"),
                        help="simulator of the validation runs (default: "
                             "the compiled engine if it runs the diagram)")
    parser.add_argument("--workers", type=whole_number(1),
                        help="processes for python-control validation runs "
                             "(default: the CPU count)")
    parser.set_defaults(handler=_command)


def _command(args):
    from flexforce.diagrams.scenario import load_scenario
    from .linear_blocks import SlidingTreatment
    scenario = load_scenario(args.scenario)
    out = Path(args.out) if args.out else Path("flexforce-out") / (
        (Path(args.scenario).stem if args.scenario else "paper") + "-linear")
    kind = args.treatment or ("describing" if scenario.sign.stc_sign == "sign"
                              else "layer")
    amplitude = args.amplitude
    if kind == "describing" and amplitude is None:
        amplitude = _boundary_layer(scenario)
    treatment = SlidingTreatment(kind, amplitude)
    summary = linear_analysis(scenario, out, phase=args.phase,
                              time=args.time,
                              treatment=treatment, grid=args.grid,
                              validate=not args.no_validate,
                              workers=args.workers, engine=args.engine,
                              progress=print)
    margins = summary["force_loop"]["margins"]
    print(f"wrote {out / 'linear.json'} and {len(summary['figures'])} "
          f"figures")
    resonances = margins["resonances_rad_s"]
    left_out = (f" (leaving out the undamped joint resonances at "
                f"{', '.join(f'{w:.4g}' for w in resonances)} rad/s, where "
                f"|L| crosses 1 too)" if resonances else "")
    print(f"  gain margin {margins['gain_margin']:.4g} at "
          f"{margins['phase_crossover_rad_s']:.4g} rad/s, phase margin "
          f"{margins['phase_margin_deg']:.4g} deg at "
          f"{margins['gain_crossover_rad_s']:.4g} rad/s{left_out}")
    unstable = summary["force_loop"]["open_loop_unstable_poles"]
    if unstable:
        print(f"  the open loop P_f has {len(unstable)} unstable poles "
              f"(largest real part {max(p['real'] for p in unstable):.3g} "
              f"1/s), so the margins alone do not decide stability")
    limits = summary["force_loop"]["limits"]
    if math.isnan(limits["kp_max"]) or math.isnan(limits["ki_max"]):
        worst = max(summary["eigenvalues"], key=lambda e: e["real"])
        print(f"  unstable at the scenario's gains (Kp = {limits['kp']:g}, "
              f"Ki = {limits['ki']:g}): largest real part "
              f"{worst['real']:.3g} 1/s, {worst['interpretation']}")
    else:
        print(f"  stable up to Kp = {limits['kp_max']:.4g} (Ki = "
              f"{limits['ki']:g}) and Ki = {limits['ki_max']:.4g} (Kp = "
              f"{limits['kp']:g})")
    if "validation" in summary:
        validation = summary["validation"]
        counts = {}
        for entry in validation["points"]:
            counts[entry["group"]] = counts.get(entry["group"], 0) + 1
        print(f"  validation ({validation['engine']}): " + "; ".join(
            f"{group} map {validation['agreement_by_map'][group]:.0f}% of "
            f"{count} points agree" for group, count in counts.items()))
    return 0


def linear_analysis(scenario, out, phase=None, treatment=None, grid=10,
                    validate=True, workers=None, engine="auto",
                    progress=None, time=0.0):
    """Run the whole linear analysis and write its files.

    Parameters
    ----------
    scenario : Scenario
    out : str or Path
        Output folder.
    phase : float, optional
        Phase of the circle's point, rad.
    treatment : SlidingTreatment, optional
    grid : int, optional
        Points per axis of the relinearised maps.
    validate : bool, optional
        Simulate the validation points and the F_d step (minutes).
    workers : int, optional
        Processes of the validation's python-control runs.
    engine : {"auto", "compiled", "python-control"}, optional
        Of the validation runs (the F_d step comparison always uses
        python-control, the reference path).
    progress : callable, optional
        Called with a line of text at each stage.
    time : float, optional
        Time of the operating point, s: from ``plant.payload_time`` on,
        the payload is in the model.

    Returns
    -------
    dict
        What ``linear.json`` holds.

    Notes
    -----
    Everything here is small-signal, about one equilibrium (with the
    scenario's model errors, if any) at which the observer's estimate is
    settled:
    gains that the maps call stable can still diverge in the paper's task,
    whose payload is a large disturbance. With the compiled engine, the
    task diverged at (G, observer pole) = (1, -10 1/s), (1, -96.5),
    (3, -50) and (10, -50), between 1.3 and 2.2 s, all stable on the map
    at t = 0; at ``time = 3`` (payload on) the first two are unstable
    (largest real parts 19.2 and 11.9 1/s), the other two stable (-1.6 and
    -5.4 1/s), their divergence beyond a linear model's reach.
    """
    import control as ct

    from . import linear_plots as plots
    from .linear_blocks import SlidingTreatment
    from .linear_loop import (force_loop, is_stable, pi_limits,
                              pi_stability_map, root_locus, stability_map)
    from .linear_validation import (FORCE_STEP, VALIDATION_HORIZON,
                                    agreement, map_validation_points,
                                    pi_validation_points, validate as run)
    from .linearize import linearize_contact, operating_point

    say = progress or (lambda text: None)
    start = clock.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    treatment = treatment or SlidingTreatment()
    say("operating point")
    point = operating_point(scenario, phase=phase, time=time)
    model = linearize_contact(scenario, treatment, point=point)
    summary = {"scenario": scenario.name, "treatment": treatment.label,
               "operating_point": point.as_dict(),
               "eigenvalues": [mode.as_dict() for mode in model.modes],
               "max_real": model.max_real}

    say("treatments of the sliding-mode terms")
    summary["treatments"] = {}
    comparison = {}
    for candidate in _treatments(scenario):
        other = linearize_contact(scenario, candidate, point=point)
        loop_here = force_loop(scenario, candidate, point)
        comparison[candidate.label] = other.eigenvalues
        summary["treatments"][candidate.label] = {
            "eigenvalues": [_complex(v) for v in other.eigenvalues],
            "max_real": other.max_real,
            "slowest_sliding_modes": [
                _complex(m.eigenvalue) for m in other.modes
                if m.interpretation.startswith("sliding")][:3],
            "gain_margin": loop_here.margins["gain_margin"],
            "phase_margin_deg": loop_here.margins["phase_margin_deg"]}

    say("force loop")
    loop = force_loop(scenario, treatment, point)
    summary["force_loop"] = {
        "margins": loop.margins, "limits": pi_limits(loop),
        "open_loop_unstable_poles": [
            _complex(pole) for pole in loop.plant.poles()
            if not is_stable([pole])],
        "kp": loop.kp, "ki": loop.ki,
        "plant_dc_gain_N_per_m": float(np.real(ct.dcgain(loop.plant)))}
    figures = [plots.plot_bode(loop, out / "force_loop_bode.png"),
               plots.plot_nyquist(loop, out / "force_loop_nyquist.png")]

    say("root loci")
    ratio = loop.ki / loop.kp
    kp_values = np.logspace(-2, 1.3, 80)
    locus = np.array([loop.closed_loop_eigenvalues(kp, ratio * kp)
                      for kp in kp_values])
    figures.append(plots.plot_root_locus(
        "force_kp", kp_values, locus, out / "root_locus_kp.png",
        default=(loop.kp, model.eigenvalues),
        note=f" with Ki / Kp = {ratio:g} 1/s held (the loop gain)"))
    gain_values = np.logspace(0, np.log10(60), 4 * grid)
    gain_locus = root_locus(scenario, "obs_gain", gain_values, treatment,
                            point)
    figures.append(plots.plot_root_locus(
        "obs_gain", gain_values, gain_locus, out / "root_locus_gain.png",
        default=(scenario.observer.gain, model.eigenvalues),
        zoom=(-3500, 60, 0, 2500)))
    summary["root_locus"] = {
        "kp": {"values": kp_values.tolist(), "ki_over_kp": ratio,
               "max_real": locus.real.max(axis=1).tolist()},
        "obs_gain": {"values": gain_values.tolist(),
                     "max_real": gain_locus.real.max(axis=1).tolist()}}

    say("stability maps")
    pi_map = pi_stability_map(loop, np.logspace(-2, 1.3, 4 * grid),
                              np.logspace(-1, 3, 4 * grid))
    observer_map = stability_map(
        scenario, "obs_gain", np.logspace(0, np.log10(60), grid),
        "obs_pole", -np.logspace(1, np.log10(300), grid)[::-1], treatment,
        point)
    # Inside the layer lambda drops out of the exact derivative; it enters
    # through the regularisation at A = phi_S.
    lambda_treatment = SlidingTreatment(
        treatment.kind, treatment.amplitude or _boundary_layer(scenario))
    lambda_map = stability_map(
        scenario, "stc_lambda", np.logspace(0, 2.7, grid), "stc_alpha",
        np.logspace(1, 4.5, grid), lambda_treatment, point)
    summary["maps"] = {"kp_ki": pi_map.as_dict(),
                       "gain_pole": observer_map.as_dict(),
                       "lambda_alpha": lambda_map.as_dict()}

    points = []
    if validate:
        say("validation: simulating the nonlinear diagram (minutes)")
        points = pi_validation_points(loop)
        points += map_validation_points(observer_map, "gain_pole")
        points += map_validation_points(lambda_map, "lambda_alpha")
        used, note = run(scenario, treatment, point, points, workers=workers,
                         engine=engine)
        summary["validation"] = {
            "engine": used, "engine_note": note,
            "horizon_s": VALIDATION_HORIZON, "force_step_N": FORCE_STEP,
            "agreement_percent": agreement(points),
            "agreement_by_map": {group: agreement(points, group)
                                 for group in summary["maps"]},
            "points": [p.as_dict() for p in points],
            "disagreements": [p.as_dict() for p in points if not p.agrees]}
        step = _step_comparison(scenario, model, point)
        step["engine"] = "python-control"
        summary["step_response"] = step
        figures.append(plots.plot_step(
            np.array(step["time_s"]), np.array(step["linear_N"]),
            np.array(step["nonlinear_N"]), out / "step_response.png",
            step["step_N"]))
    default = (scenario.force.kp, scenario.force.ki)
    figures.append(plots.plot_stability_map(
        pi_map, out / "map_kp_ki.png", points, default,
        "Force PI (from the loop broken at dx)"))
    figures.append(plots.plot_stability_map(
        observer_map, out / "map_gain_pole.png", points,
        (scenario.observer.gain, float(np.real(scenario.observer.poles[0]))),
        f"Observer gain and triple pole ({treatment.label})"))
    figures.append(plots.plot_stability_map(
        lambda_map, out / "map_lambda_alpha.png", points,
        (float(np.max(scenario.stc.lam)), float(np.max(scenario.stc.alpha))),
        f"Super-twisting gains ({lambda_treatment.label})"))
    figures.append(plots.plot_treatments(comparison, out / "treatments.png"))
    summary["figures"] = [Path(f).name for f in figures]
    summary["wall_time_s"] = clock.perf_counter() - start
    (out / "linear.json").write_text(json.dumps(_jsonable(summary),
                                                indent=1))
    return summary


def _boundary_layer(scenario):
    """phi_S of the sign the controller uses (fuzzy_phi_s or stc_phi)."""
    sign = scenario.sign
    return float(np.max(sign.fuzzy_phi_s if sign.stc_sign == "fuzzy"
                        else sign.stc_phi))


def _treatments(scenario):
    """The treatments compared: the layer's and describing functions."""
    from .linear_blocks import SlidingTreatment
    sign = scenario.sign
    phi = _boundary_layer(scenario)
    candidates = []
    if sign.stc_sign != "sign":
        candidates += [SlidingTreatment("layer"),
                       SlidingTreatment("layer", phi)]
    candidates += [SlidingTreatment("describing", factor * phi)
                   for factor in (1.0, 5.0, 25.0)]
    return candidates


def _step_comparison(scenario, model, point, step=5.0, horizon=0.3):
    """F after a step of F_d: the linear model and the nonlinear diagram."""
    import control as ct

    from .linear_validation import simulate_step
    run_time, force = simulate_step(scenario, point.position, point.state, {},
                                    horizon=horizon, step=step,
                                    time=point.time)
    output = model.system.output_labels.index("F")
    response = ct.forced_response(model.system[output, 0], run_time,
                                  np.full(run_time.size, step))
    linear = np.asarray(response.outputs).reshape(-1)
    nonlinear = force - point.force
    return {"step_N": step, "time_s": run_time.tolist(),
            "linear_N": linear.tolist(), "nonlinear_N": nonlinear.tolist(),
            "max_difference_N": float(np.max(np.abs(linear - nonlinear)))}


def _complex(value):
    return {"real": float(np.real(value)), "imag": float(np.imag(value))}


def _jsonable(value):
    """Plain JSON values; non-finite numbers become null."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (complex, np.complexfloating)):
        return _complex(value)
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value
