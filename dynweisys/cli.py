"""Command line: ``dynweisys COMMAND ...``.

Degrees and bar appear here, at the edge; everything below works in SI.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

__all__ = ["main"]


def _floats(text: str, n: int, what: str) -> list[float]:
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        raise SystemExit(f"dynweisys: {what} must be {n} comma-separated numbers, got {text!r}") from None
    if len(vals) != n:
        raise SystemExit(f"dynweisys: {what} must be {n} comma-separated numbers, got {text!r}")
    return vals


def _cmd_show(args: argparse.Namespace) -> int:
    from .machine import MachineDescriptionError
    from .model import LoaderModel, UnreachablePoseError
    from .show import save_side_view

    try:
        lm = LoaderModel(args.urdf)
        if args.strokes:
            s1, s2 = _floats(args.strokes, 2, "--strokes")
            phi_bm, phi_4 = lm.angles_from_strokes(s1, s2)
        elif args.pose:
            phi_bm, phi_4 = np.radians(_floats(args.pose, 2, "--pose"))
        else:
            phi_bm, phi_4 = (lm.spec.assembly_q.get(lm.spec.j1, 0.0), lm.spec.assembly_q.get(lm.spec.j2, 0.0))
        q = lm.solve(phi_bm, phi_4)
    except (MachineDescriptionError, UnreachablePoseError) as exc:
        print(f"dynweisys show: {exc}", file=sys.stderr)
        return 2
    out = save_side_view(lm, q, args.output)
    strokes = lm.strokes(phi_bm, phi_4, q=q)
    rm = lm.reduced_model(phi_bm, phi_4)
    print(f"{lm.spec.name}: phi_BM = {np.degrees(phi_bm):.2f} deg, phi_4 = {np.degrees(phi_4):.2f} deg, "
          + ", ".join(f"{f} stroke = {s * 1000:.1f} mm" for f, s in strokes.items()))
    print(f"m_Sum = {rm.m_sum:.1f} kg, r_cogSum (K3) = [{rm.r_cog_sum[0]:.4f}, 0, {rm.r_cog_sum[2]:.4f}] m, "
          f"Theta_Sum = {rm.theta_sum:.2f} kg m^2")
    eq = lm.static_equilibrium(phi_bm, phi_4)
    print("static cylinder forces (empty, level): " + ", ".join(f"{f} {v / 1000:.2f} kN" for f, v in eq.items()))
    print(f"wrote {out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dynweisys", description="Dynamic, CoG-independent loader weighing.")
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("show", help="draw the loader at a pose (side view PNG)")
    s.add_argument("urdf", nargs="?", default=None, help="machine URDF (default: the bundled reference loader)")
    s.add_argument("--pose", help="PHI_BM_DEG,PHI_4_DEG (boom up is negative)")
    s.add_argument("--strokes", help="BOOM_M,BUCKET_M cylinder pin-to-pin lengths")
    s.add_argument("-o", "--output", default="loader.png", type=Path)
    s.set_defaults(func=_cmd_show)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
