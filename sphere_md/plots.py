"""Figures of the paper, redrawn from data (matplotlib, Agg backend; every function takes data, not runs).

figure_sphere      Fig. 1: the disks on the sphere between the two parallels, orthographic view, each disk
                   drawn as its true geodesic circle (radius d/2 measured on the sphere); several panels
                   side by side (e.g. initial and final state)
figure_ke_curves   Figs. 2-3: total kinetic energy vs time for several values of one parameter, mean over
                   replicas with a shaded band of one standard error, optionally with the rigid-rotation
                   part and the mechanical energy on further panels
figure_mechanism   Fig. 4: one collision on the sphere: velocities before/after in the tangent plane at
                   the contact, and the KE split into rigid rotation about z and the rest across the impact
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import PolyCollection  # noqa: E402


def _view_basis(elevation_deg: float, azimuth_deg: float):
    """Orthonormal (right, up, toward-viewer) vectors of an orthographic camera."""
    el, az = np.radians(elevation_deg), np.radians(azimuth_deg)
    toward = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    right = np.array([-np.sin(az), np.cos(az), 0.0])
    up = np.cross(toward, right)
    return right, up, toward


def _unit(theta, phi):
    return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)


def geodesic_circle(theta, phi, radius, circle_radius, points: int = 24):
    """Points (.., points, 3) of the circle of geodesic radius ``circle_radius`` around (theta, phi) on R S^2.

    x(psi) = R [n cos(a) + (cos(psi) e_theta + sin(psi) e_phi) sin(a)], a = circle_radius / R.
    """
    theta, phi = np.asarray(theta, np.float64)[..., None], np.asarray(phi, np.float64)[..., None]
    psi = np.linspace(0, 2 * np.pi, points, endpoint=False)
    a = (np.asarray(circle_radius) / radius)[..., None, None]
    n = _unit(theta, phi)
    e_theta = np.stack([np.cos(theta) * np.cos(phi), np.cos(theta) * np.sin(phi), -np.sin(theta)], -1)
    e_phi = np.stack([-np.sin(phi), np.cos(phi), np.zeros_like(phi)], -1)
    ring = np.cos(psi)[:, None] * e_theta + np.sin(psi)[:, None] * e_phi
    return radius * (n * np.cos(a) + ring * np.sin(a))


def draw_sphere(ax, theta, phi, radius, latitude_deg, diameter=None, active=None, color=None,
                elevation=20.0, azimuth=-60.0, title=None, cmap="viridis", color_label=None):
    """Draw disks on the sphere (visible hemisphere only), the sphere's outline and the two parallels."""
    theta, phi = np.asarray(theta, np.float64), np.asarray(phi, np.float64)  # float32 overflows in the projection
    active = np.ones(theta.shape, bool) if active is None else np.asarray(active, bool)
    diameter = np.ones(theta.shape) if diameter is None else np.asarray(diameter)
    right, up, toward = _view_basis(elevation, azimuth)
    keep = active & (_unit(theta, phi) @ toward > 0)
    circles = geodesic_circle(theta[keep], phi[keep], radius, 0.5 * diameter[keep])
    polys = np.stack([circles @ right, circles @ up], -1)
    values = None if color is None else np.asarray(color, np.float64)[keep]
    collection = PolyCollection(polys, array=values, cmap=cmap if values is not None else None,
                                facecolors=None if values is not None else "tab:orange",
                                edgecolors="k", linewidths=0.3)
    ax.add_collection(collection)
    psi = np.linspace(0, 2 * np.pi, 361)
    ax.plot(radius * np.cos(psi), radius * np.sin(psi), color="0.4", lw=0.8)
    for lat, style in ((latitude_deg, "-"), (-latitude_deg, "-"), (0.0, ":")):
        t = np.full_like(psi, np.pi / 2 - np.radians(lat))
        ring = radius * _unit(t, psi)
        front = ring @ toward >= 0
        xy = np.stack([ring @ right, ring @ up], -1)
        xy_front = np.where(front[:, None], xy, np.nan)
        xy_back = np.where(~front[:, None], xy, np.nan)
        ax.plot(*xy_front.T, color="tab:blue", lw=1.2, ls=style)
        ax.plot(*xy_back.T, color="tab:blue", lw=0.6, ls="--", alpha=0.5)
    ax.set_aspect("equal")
    ax.set_xlim(-1.05 * radius, 1.05 * radius)
    ax.set_ylim(-1.05 * radius, 1.05 * radius)
    ax.set_xlabel("x in the view plane [d]")
    ax.set_ylabel("height in the view plane [d]")
    if title:
        ax.set_title(title)
    if values is not None:
        ax.figure.colorbar(collection, ax=ax, shrink=0.7, label=color_label)
    return collection


def figure_sphere(panels, radius, latitude_deg, path, suptitle=None):
    """Fig. 1: ``panels`` is a list of dicts(theta=, phi=, title=, [active=, diameter=, color=, color_label=])."""
    fig, axes = plt.subplots(1, len(panels), figsize=(5.2 * len(panels), 5.0), squeeze=False)
    for ax, panel in zip(axes[0], panels, strict=True):
        draw_sphere(ax, panel["theta"], panel["phi"], radius, latitude_deg, diameter=panel.get("diameter"),
                    active=panel.get("active"), color=panel.get("color"), title=panel.get("title"),
                    color_label=panel.get("color_label"))
    if suptitle:
        fig.suptitle(suptitle)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def mean_and_stderr(values, axis):
    """Mean over ``axis`` and its standard error s / sqrt(K) (zero for a single replica)."""
    values = np.asarray(values, dtype=float)
    k = values.shape[axis]
    mean = values.mean(axis=axis)
    stderr = values.std(axis=axis, ddof=1) / np.sqrt(k) if k > 1 else np.zeros_like(mean)
    return mean, stderr


ENERGY_ROWS = (
    ("kinetic_energy", "total kinetic energy [m g d]"),
    ("kinetic_energy_nonrotational", "KE minus rigid rotation about z [m g d]"),
    ("mechanical_energy", "KE + PE [m g d]"),
    ("dissipated_energy", "dissipated work W [m g d]"),
)


LOG_ROWS = ("kinetic_energy", "kinetic_energy_nonrotational", "interacting", "free")


def figure_ke_curves(columns, path, *, suptitle=None, rows=ENERGY_ROWS):
    """Figs. 2-3: one column per study, one row per energy; mean over replicas, band = 1 standard error.

    ``columns`` is a list of dicts(title=, legend_title=, time=(T,), curves={label: {row_name: (replica, T)}}),
    ``rows`` the (row_name, y label) pairs to draw: by default the total KE, the KE without its rigid-rotation
    part L_z^2 / (2 I), the mechanical energy and the dissipated work, so that what grows can be told apart
    (E_mech + W stays at E_mech(0): the audit).
    """
    n_rows, n_cols = len(rows), len(columns)
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(4.6 * n_cols + 0.6, 2.9 * n_rows + 0.8), sharex="col",
                             squeeze=False)
    for col, spec in enumerate(columns):
        colors = plt.cm.viridis(np.linspace(0.0, 0.85, max(len(spec["curves"]), 1)))
        for row, (name, label_y) in enumerate(rows):
            ax = axes[row, col]
            for color, (label, data) in zip(colors, spec["curves"].items(), strict=False):
                mean, err = mean_and_stderr(data[name], 0)
                ax.plot(spec["time"], mean, color=color, label=str(label), lw=1.3)
                ax.fill_between(spec["time"], mean - err, mean + err, color=color, alpha=0.25, lw=0)
            ax.grid(alpha=0.3)
            if name in LOG_ROWS:  # the late plateau is 1e-3..1e-5 of the peak: only a log axis shows it
                ax.set_yscale("log")
            if col == 0:
                ax.set_ylabel(label_y)
        axes[0, col].set_title(spec["title"], fontsize=10)
        axes[0, col].legend(title=spec.get("legend_title"), fontsize=8, title_fontsize=8, ncol=2)
        axes[-1, col].set_xlabel("time [sqrt(d/g)]")
    if suptitle:
        fig.suptitle(suptitle)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def figure_mechanism(collision: dict, path):
    """Fig. 4 from :func:`sphere_md.studies.mechanism.collision_data`'s dict.

    Left: the two disks' velocities before (dashed) and after (solid) the impact, transported to the tangent
    plane at the contact point (e_phi to the right, -e_theta up), with their sums. Right: KE, its rigid-
    rotation part L_z^2 / (2 I) and the rest, through the collision.
    """
    fig, (left, right) = plt.subplots(1, 2, figsize=(11.0, 4.6))
    colors = ("tab:red", "tab:blue")
    for k in range(2):
        for when, style in (("before", "--"), ("after", "-")):
            vx, vy = collision[f"velocity_{when}"][k]
            x0, y0 = collision["centres"][k]
            left.annotate("", xy=(x0 + vx, y0 + vy), xytext=(x0, y0),
                          arrowprops=dict(arrowstyle="->", color=colors[k], ls=style, lw=1.6))
        left.add_patch(plt.Circle(collision["centres"][k], 0.5, fill=False, color=colors[k]))
    for when, style in (("before", "--"), ("after", "-")):
        total = np.sum(collision[f"velocity_{when}"], axis=0)
        left.annotate("", xy=tuple(total), xytext=(0, 0),
                      arrowprops=dict(arrowstyle="->", color="k", ls=style, lw=1.2))
    left.plot([], [], "k--", label="before impact")
    left.plot([], [], "k-", label="after impact (black: sum of the two)")
    left.set_aspect("equal")
    span = 1.2 + np.max(np.abs(np.concatenate([collision["velocity_before"], collision["velocity_after"]])))
    left.set_xlim(-span, span)
    left.set_ylim(-span, span)
    left.set_xlabel("along e_phi at the contact [d, or sqrt(g d) for arrows]")
    left.set_ylabel("along -e_theta (north) at the contact")
    left.set_title("velocities in the tangent plane at the contact")
    left.legend(fontsize=8, loc="lower left")
    t = collision["time"]
    right.plot(t, collision["kinetic_energy"], label="total KE", color="k")
    right.plot(t, collision["kinetic_energy_rotation"], label="rigid rotation about z, L_z^2/(2I)", color="tab:green")
    right.plot(t, collision["kinetic_energy"] - collision["kinetic_energy_rotation"], label="rest", color="tab:purple")
    right.axvspan(*collision["contact_interval"], color="0.85", label="in contact")
    right.set_xlabel("time [sqrt(d/g)]")
    right.set_ylabel("energy [m g d]")
    right.set_title("kinetic energy through the collision")
    right.legend(fontsize=8)
    right.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
