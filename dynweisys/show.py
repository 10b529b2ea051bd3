"""Side-view drawing of a loader at a pose: joints, links, cylinders, IMUs and CoGs.

The drawing is built from the machine description only (any URDF with a ``<dynweisys>``
element), so a user can check that the geometry of their own machine is right.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin

from .model import LoaderModel

__all__ = ["plot_side_view", "save_side_view"]


def _xz(p) -> tuple[float, float]:
    return float(p[0]), float(p[2])


def plot_side_view(lm: LoaderModel, q: np.ndarray, ax=None, side: float = 1.0, title: str | None = None):
    """Draw the loader at configuration ``q`` in the side view of K2 (x forward, z up).

    Parameters
    ----------
    lm : LoaderModel
    q : ndarray (nq,)
        Full configuration, e.g. from :meth:`LoaderModel.solve`.
    ax : matplotlib Axes, optional
    side : float
        Draw the parts whose y has this sign (+1 left, −1 right); bodies on y = 0 always.

    Returns
    -------
    matplotlib Axes
    """
    import matplotlib.pyplot as plt

    m, d = lm.model, lm.data
    pin.forwardKinematics(m, d, q)
    pin.updateFramePlacements(m, d)
    pin.centerOfMass(m, d, q)
    if ax is None:
        _, ax = plt.subplots(figsize=(9, 6))
    cyl_joints = {c.joint for c in lm.spec.cylinders}

    def on_side(p):
        return abs(p[1]) < 1e-9 or np.sign(p[1]) == np.sign(side)

    # every body: a polygon through its joint origin and the origins of its child joints and closure frames
    pts_of = {i: [d.oMi[i].translation] for i in range(m.njoints)}
    for i in range(1, m.njoints):
        pts_of[m.parents[i]].append(d.oMi[i].translation)
    for c in lm.spec.closures:
        for f in (c.frame_a, c.frame_b):
            fid = m.getFrameId(f)
            pts_of[m.frames[fid].parentJoint].append(d.oMf[fid].translation)
    for i in range(1, m.njoints):
        name = m.names[i]
        pts = [p for p in pts_of[i] if on_side(p)]
        if len(pts) < 2 or name in cyl_joints:
            continue
        pts = np.array(pts)
        c0 = pts.mean(axis=0)
        order = np.argsort(np.arctan2(pts[:, 2] - c0[2], pts[:, 0] - c0[0]))
        poly = pts[order] if len(pts) > 2 else pts
        if len(pts) > 2:
            poly = np.vstack([poly, poly[:1]])
        lw = 4 if name in (lm.spec.j1, lm.spec.j2) else 2
        ax.plot(poly[:, 0], poly[:, 2], "-", lw=lw, color="tab:olive" if name == lm.spec.j1 else "tab:green", alpha=0.8)
    # cylinders: barrel from base pin, rod to the rod eye
    for cyl in lm.spec.cylinders:
        jr = m.getJointId(cyl.joint)
        jb = m.parents[jr]
        base, eye = d.oMi[jb].translation, d.oMi[jr].translation
        if not on_side(base):
            continue
        ax.plot(*zip(_xz(base), _xz(eye), strict=True), "-", lw=3, color="0.75")
        barrel_end = base + 0.55 * (eye - base)
        ax.plot(*zip(_xz(base), _xz(barrel_end), strict=True), "-", lw=7, color="tab:red", alpha=0.8)
        ax.annotate(f"{cyl.function} {q[m.joints[jr].idx_q] * 1000:.0f} mm", _xz(0.5 * (base + eye)),
                    fontsize=7, color="tab:red")
    # joints
    for i in range(1, m.njoints):
        p = d.oMi[i].translation
        if on_side(p):
            big = m.names[i] in (lm.spec.j1, lm.spec.j2)
            ax.plot(*_xz(p), "o", ms=9 if big else 5, mfc="white", mec="k")
            if big:
                ax.annotate(m.names[i], _xz(p), xytext=(6, 6), textcoords="offset points", fontsize=9, weight="bold")
    # CoGs of each body
    for i in range(1, m.njoints):
        inert = m.inertias[i]
        if inert.mass <= 0:
            continue
        c = d.oMi[i].act(inert.lever)
        if on_side(c):
            ax.plot(*_xz(c), "x", color="tab:blue", ms=6)
    com = d.com[0]
    ax.plot(*_xz(com), marker="$\\oplus$", color="tab:blue", ms=14, ls="none", label=f"loader CoG ({lm.m_sum:.1f} kg)")
    # IMUs with their sensor x axis
    for imu in lm.spec.imus:
        oMs = d.oMf[m.getFrameId(imu.frame)]
        p = oMs.translation
        ax.plot(*_xz(p), "s", color="tab:purple", ms=7)
        xa = oMs.rotation[:, 0] * 0.25
        ax.annotate("", xy=_xz(p + xa), xytext=_xz(p), arrowprops=dict(arrowstyle="->", color="tab:purple"))
        ax.annotate(imu.name, _xz(p), xytext=(5, -12), textcoords="offset points", fontsize=8, color="tab:purple")
    pl = d.oMf[m.getFrameId(lm.spec.payload_frame)].translation
    ax.plot(*_xz(pl), "*", color="tab:orange", ms=12, ls="none", label="assumed payload point")
    i1 = lm.independent
    ax.set_title(title or f"{lm.spec.name}: φ_BM = {np.degrees(q[i1[0]]):.1f}°, φ_4 = {np.degrees(q[i1[1]]):.1f}° "
                 "(side view, K2)")
    ax.set_xlabel("x [m] (forward)")
    ax.set_ylabel("z [m] (up)")
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8, framealpha=0.6)
    return ax


def save_side_view(lm: LoaderModel, q: np.ndarray, path: str | Path, **kw) -> Path:
    """Draw :func:`plot_side_view` into a PNG (or any matplotlib format) and return the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 6.5))
    plot_side_view(lm, q, ax=ax, **kw)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
