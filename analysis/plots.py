"""Figures of a run: the paper's Figures 6 to 14 and a one-page overview."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["paper_figures", "FIGURES"]

FIGURES = {
    "fig06_joint_angles.png": "Joint angles q and q_d (Fig. 6)",
    "fig07_motor_angles.png": "Motor angles theta and theta_d (Fig. 7)",
    "fig08_joint_errors.png": "Joint errors q - q_d (Fig. 8)",
    "fig09_motor_errors.png": "Motor errors theta - theta_d (Fig. 9)",
    "fig10_cartesian_path.png": "Contact point in the wall plane (Fig. 10)",
    "fig11_cartesian_errors.png": "Cartesian errors p - p_d (Fig. 11)",
    "fig12_force.png": "Contact force F and F_d (Fig. 12)",
    "fig13_force_error.png": "Force error F - F_d (Fig. 13)",
    "fig14_flexibility.png": "Flexibility effect theta - q (Fig. 14)",
    "overview.png": "One-page overview",
}
"""File names of :func:`paper_figures` and what each shows."""


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


_MARK_STYLE = dict(color="0.4", ls="--", lw=0.8)


def _mark(ax, disturbance_time, label=None):
    """The disturbance's dashed line; ``label`` names it in a legend."""
    if disturbance_time is not None:
        ax.axvline(disturbance_time, label=label, **_MARK_STYLE)


def _error_limits(ax, time, values, after):
    """Zoom on the errors after the start transient (it would hide them)."""
    later = values[time >= after]
    if later.size and np.all(np.isfinite(later)):
        bound = 1.2 * np.max(np.abs(later))
        if bound > 0:
            ax.set_ylim(-bound, bound)


def _joint_panels(plt, time, pairs, ylabel, title, disturbance_time,
                  scale=1.0, zoom_after=None, disturbance_label=None):
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(8, 6.5))
    for joint, ax in enumerate(axes):
        for values, label, style in pairs:
            ax.plot(time, values[:, joint] * scale, style, lw=1, label=label)
        ax.set_ylabel(ylabel.format(joint=joint + 1))
        ax.grid(alpha=0.3)
        _mark(ax, disturbance_time, disturbance_label if joint == 0 else None)
        if zoom_after is not None:
            _error_limits(ax, time, pairs[0][0][:, joint] * scale, zoom_after)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def paper_figures(result, out_dir, disturbance_time=None,
                  wall_normal=(1.0, 0.0, 0.0), plane_axes=(1, 2),
                  zoom_after=0.5, disturbance_label="payload"):
    """Write the paper's Figures 6 to 14 and an overview as PNG files.

    Parameters
    ----------
    result : SimulationResult
    out_dir : path
    disturbance_time : float, optional
        Marked with a dashed line on every time plot.
    disturbance_label : str, optional
        What the dashed line is called in the legends (the paper's task
        adds its payload then).
    wall_normal : array_like of 3, optional
    plane_axes : (int, int), optional
        Base axes spanning the wall plane (y and z for the default wall).
    zoom_after : float, optional
        Error plots are scaled to the errors after this time, s (the start
        transient is larger by orders of magnitude; see the overview).

    Returns
    -------
    list of Path
    """
    plt = _pyplot()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t = result.time
    s = result.signals
    mark = disturbance_time
    mark_label = disturbance_label
    zoom_note = f" (scaled to t > {zoom_after:g} s)"
    axis_names = "xyz"
    written = []

    def save(fig, name):
        path = out_dir / name
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)

    save(_joint_panels(plt, t, [(s["q"], "q", "-"), (s["q_d"], "q_d", "--")],
                       "q{joint} [rad]", FIGURES["fig06_joint_angles.png"],
                       mark, disturbance_label=mark_label),
         "fig06_joint_angles.png")
    save(_joint_panels(plt, t, [(s["theta"], "theta", "-"),
                                (s["theta_d"], "theta_d", "--")],
                       "theta{joint} [rad]",
                       FIGURES["fig07_motor_angles.png"], mark,
                       disturbance_label=mark_label),
         "fig07_motor_angles.png")
    save(_joint_panels(plt, t, [(s["q"] - s["q_d"], "q - q_d", "-")],
                       "e_q{joint} [mrad]", FIGURES["fig08_joint_errors.png"]
                       + zoom_note, mark, 1e3, zoom_after, mark_label),
         "fig08_joint_errors.png")
    save(_joint_panels(plt, t, [(s["theta"] - s["theta_d"],
                                 "theta - theta_d", "-")],
                       "e_theta{joint} [mrad]",
                       FIGURES["fig09_motor_errors.png"] + zoom_note, mark,
                       1e3, zoom_after, mark_label), "fig09_motor_errors.png")

    first, second = plane_axes
    fig, ax = plt.subplots(figsize=(6, 6))
    ax.plot(s["p_d"][:, first], s["p_d"][:, second], "k--", lw=1,
            label="desired circle p_d")
    ax.plot(s["p"][:, first], s["p"][:, second], lw=1, label="contact point p")
    ax.set_xlabel(f"{axis_names[first]} [m]")
    ax.set_ylabel(f"{axis_names[second]} [m]")
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(FIGURES["fig10_cartesian_path.png"])
    fig.tight_layout()
    save(fig, "fig10_cartesian_path.png")

    error = s["p"] - s["p_d"]
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(8, 6.5))
    for k, ax in enumerate(axes):
        ax.plot(t, error[:, k] * 1e3, lw=1)
        ax.set_ylabel(f"{axis_names[k]} - {axis_names[k]}_d [mm]")
        ax.grid(alpha=0.3)
        _mark(ax, mark, mark_label if k == 0 else None)
    normal_axis = int(np.argmax(np.abs(wall_normal)))
    axes[normal_axis].set_title(
        "along the wall normal the error is the penetration that makes "
        "the force", fontsize=8, loc="right")
    for k in plane_axes:
        _error_limits(axes[k], t, error[:, k] * 1e3, zoom_after)
    if mark is not None and mark_label:
        axes[0].legend(loc="lower right", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    # Only the in-plane panels are zoomed; the normal one shows the whole
    # penetration.
    in_plane = " and ".join(axis_names[k] for k in plane_axes)
    fig.suptitle(FIGURES["fig11_cartesian_errors.png"]
                 + f" ({in_plane} scaled to t > {zoom_after:g} s)")
    fig.tight_layout()
    save(fig, "fig11_cartesian_errors.png")

    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.plot(t, s["F"], lw=1, label="F")
    ax.plot(t, s["F_d"], "k--", lw=1, label="F_d")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("normal force [N]")
    ax.grid(alpha=0.3)
    _mark(ax, mark, mark_label)
    ax.legend(fontsize=8)
    ax.set_title(FIGURES["fig12_force.png"])
    fig.tight_layout()
    save(fig, "fig12_force.png")

    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.plot(t, s["F"] - s["F_d"], lw=1)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("F - F_d [N]")
    ax.grid(alpha=0.3)
    _mark(ax, mark, mark_label)
    if mark is not None and mark_label:
        ax.legend(loc="upper right", fontsize=8)
    _error_limits(ax, t, s["F"] - s["F_d"], zoom_after)
    ax.set_title(FIGURES["fig13_force_error.png"] + zoom_note)
    fig.tight_layout()
    save(fig, "fig13_force_error.png")

    save(_joint_panels(plt, t, [(s["theta"] - s["q"], "theta - q", "-")],
                       "theta{joint} - q{joint} [mrad]",
                       FIGURES["fig14_flexibility.png"], mark, 1e3,
                       disturbance_label=mark_label),
         "fig14_flexibility.png")

    fig, axes = plt.subplots(2, 3, figsize=(14, 7.5))
    panels = [
        (axes[0, 0], s["F"], "F [N]", "contact force"),
        (axes[0, 1], np.linalg.norm(
            error - np.outer(error @ np.asarray(wall_normal), wall_normal),
            axis=1) * 1e3, "in-plane error [mm]", "tracking error in the wall plane"),
        (axes[0, 2], (s["q"] - s["q_d"]) * 1e3, "q - q_d [mrad]",
         "joint errors"),
        (axes[1, 0], s["tau"], "tau [N m]", "motor torques"),
        (axes[1, 1], (s["theta"] - s["q"]) * 1e3, "theta - q [mrad]",
         "joint deflection"),
        (axes[1, 2], (s["q_hat"] - s["q"]) * 1e3, "q_hat - q [mrad]",
         "observer error"),
    ]
    for ax, values, ylabel, title in panels:
        # A single curve in C3, a colour no joint uses in the legend.
        ax.plot(t, values, lw=0.8, **({"color": "C3"} if np.ndim(values) == 1
                                     else {}))
        ax.set_title(title, fontsize=10)
        ax.set_ylabel(ylabel)
        ax.set_xlabel("time [s]")
        ax.grid(alpha=0.3)
        _mark(ax, mark)
    axes[0, 0].lines[0].set_label("F")
    axes[0, 0].plot(t, s["F_d"], "k--", lw=0.8, label="F_d")
    axes[0, 0].legend(loc="lower right", fontsize=8)
    # One legend for the four three-joint panels (and the dashed line of
    # every panel), between the title and the panels.
    key = [plt.Line2D([], [], color=f"C{joint}", lw=1.5,
                      label=f"joint {joint + 1}") for joint in range(3)]
    if mark is not None and mark_label:
        key.append(plt.Line2D([], [], label=f"{mark_label} "
                              f"(t = {mark:g} s)", **_MARK_STYLE))
    fig.legend(handles=key, loc="upper center", ncol=len(key), fontsize=9,
               frameon=False, bbox_to_anchor=(0.5, 0.955))
    fig.suptitle("Hybrid force/position control of the flexible-joint PUMA "
                 "560: overview")
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    save(fig, "overview.png")
    return written
