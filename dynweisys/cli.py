"""Command line: ``dynweisys COMMAND ...``.

Degrees and bar appear here, at the edge; everything below works in SI.
"""

from __future__ import annotations

import argparse
import sys
import time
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


def _cmd_demo(args: argparse.Namespace) -> int:
    from .demo import run_demo

    r = run_demo(args.machine, args.calibration, payload=args.payload, seed=args.seed, unit=args.unit,
                 out_dir=args.output, effects=args.effects, progress=not args.quiet)
    print(f"{r['machine']}: working cycle with a known payload of {r['payload']:.0f} kg "
          f"(calibration: {r['calibration'] or 'none, nominal parameters'})")
    print(f"  DynWeiSys cycle median   {r['cycle_median']:8.1f} kg  error {r['error_kg']:+7.1f} kg = "
          f"{r['error_pct_capacity']:+.2f} % of the {r['capacity']:.0f} kg capacity")
    if np.isfinite(r["common_median"]):
        e = r["common_median"] - r["payload"]
        print(f"  common system (A.7)      {r['common_median']:8.1f} kg  error {e:+7.1f} kg = "
              f"{100 * e / r['capacity']:+.2f} % of capacity")
    print(f"  valid readings while lifted: {100 * r['valid_fraction']:.0f} %")
    print(f"wrote {r['plot']} and {r['csv']}")
    return 0


def _cmd_weigh(args: argparse.Namespace) -> int:
    from .importers import load_mapping, read_any
    from .weigher import Weigher

    if args.mapping:
        mapping, options = load_mapping(args.mapping)
        rec = read_any(args.recording, mapping=mapping, **options)
    else:
        rec = read_any(args.recording)
    w = Weigher(args.machine, args.calibration, model=args.model, friction=not args.no_friction)
    if args.progress or len(rec.time) > 60_000:
        from tqdm import tqdm

        stream = w.stream()
        keys = list(rec.channels)
        rows = [stream.update({"t": t, **{k: rec.channels[k][i] for k in keys}})
                for i, t in enumerate(tqdm(rec.time, unit="sample", desc="weighing"))]
        mass = np.array([r.mass for r in rows])
        status = [r.status for r in rows]
        res = None
    else:
        res = w.run(rec)
        mass, status = res.mass, res.status_names()
    out = Path(args.output)
    if res is not None:
        res.to_csv(out)
    else:
        out.write_text("time_s,mass_kg,status\n" + "".join(f"{t:.4f},{m:.3f},{s}\n" for t, m, s in zip(rec.time, mass, status, strict=True)))
    valid = np.isfinite(mass)
    print(f"{len(mass)} samples, {valid.sum()} with a payload; median of the valid readings "
          f"{np.nanmedian(mass) if valid.any() else float('nan'):.1f} kg; wrote {out}")
    if args.plot:
        from .report import plot_payload

        png = plot_payload(rec.time, mass, np.nan, w.lm.spec.capacity, out.with_suffix(".png"))
        print(f"wrote {png}")
    return 0


def _cmd_simulate(args: argparse.Namespace) -> int:
    from .sim.scenarios import SCENARIOS, simulate_main

    if args.scenario not in SCENARIOS:
        print(f"dynweisys simulate: unknown scenario {args.scenario!r}; known: {', '.join(sorted(SCENARIOS))}",
              file=sys.stderr)
        return 2
    r = simulate_main(args.scenario, seed=args.seed, out_dir=args.output, urdf_path=args.machine,
                      effects=args.effects, progress=not args.quiet)
    print(f"simulated {r['simulated']:.1f} s in {r['wall_time']:.1f} s; wrote {r['recording']} and {r['truth']}")
    return 0


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from .calibration.procedures import calibrate_main

    rec = calibrate_main(args.procedure, args.recordings, machine=args.machine, output=args.output, plot=args.plot)
    entry = rec.get(args.procedure) if args.procedure in rec else None
    if entry is not None:
        for k, (v, u) in entry.values.items():
            print(f"  {k} = {v} {u}")
        for wmsg in entry.warnings:
            print(f"  warning: {wmsg}")
    print(f"wrote {args.output or 'calibration/<machine>.toml'}")
    return 0


def _cmd_diagnose(args: argparse.Namespace) -> int:
    from .gap.report import diagnose_main
    from .gap.residuals import from_weigh_result
    from .recording import load_recording
    from .weigher import Weigher

    if len(args.payload) not in (1, len(args.recordings)):
        print(f"error: --payload takes one value for all recordings or one per recording "
              f"({len(args.recordings)}), got {len(args.payload)}", file=sys.stderr)
        return 2

    def make_table(path, machine, calibration, payload):
        rec = load_recording(path)
        w = Weigher(machine, calibration)
        res = w.run(rec, angle_sensitivities=True, oil_torques=True)
        table = from_weigh_result(res, payload, rec, recording_name=Path(path).stem)
        if payload > 0:  # a test weight: only its lifted phases (the weighing logic's lifts) count
            table.valid &= _lifted(res, w.lm)
        return table

    from .model import LoaderModel

    ref_pay = args.reference_payload
    if bool(args.reference) != (ref_pay is not None) or (
            args.reference and len(ref_pay) not in (1, len(args.reference))):
        print("error: --reference needs --reference-payload, one value for all reference recordings or "
              f"one per recording ({len(args.reference or [])}), and --reference-payload needs --reference",
              file=sys.stderr)
        return 2
    cap = LoaderModel(args.machine).spec.capacity
    payload = args.payload[0] if len(args.payload) == 1 else args.payload
    extra = {}
    if args.reference:
        extra = {"reference": args.reference,
                 "reference_payload": ref_pay[0] if len(ref_pay) == 1 else ref_pay}
    diagnose_main(args.recordings, args.machine, args.calibration, payload, args.output,
                  make_table=make_table, capacity=cap, lowpass_hz=args.lowpass, **extra)
    return 0


def _lifted(res, lm) -> np.ndarray:
    """Samples at which the weighing logic holds a lifted load: its state is "lifted" (not on the
    ground, not dumping, no drop pending), less one short-median window before each drop (the
    detector sees a drop that late)."""
    from .logic import LogicConfig, WeighingLogic

    config = LogicConfig.for_machine(lm)
    logic = WeighingLogic(config)
    logic.run(res.time, res.mass, res.flags, boom_stroke=res.signals.get("stroke_boom"),
              boom_velocity=res.signals.get("stroke_velocity_boom"), bucket_stroke=res.signals.get("stroke_bucket"))
    mask = logic.trace == "lifted"
    t = np.asarray(res.time, dtype=float)
    ends = np.flatnonzero(mask[:-1] & ~mask[1:])  # last lifted sample before a drop or dump
    for e in ends:
        mask[(t > t[e] - config.short_window) & (t <= t[e])] = False
    return mask


def _cmd_import(args: argparse.Namespace) -> int:
    from .importers import convert_file

    rec, paths = convert_file(args.source, args.output, args.mapping)
    print(f"{len(rec.time)} samples, channels {', '.join(sorted(rec.channels))}; wrote {paths[0]}")
    return 0


def _gap_effects(text: str, pairs):
    """``--effects a,b`` → (names, those of ``pairs`` with both members among them); ValueError if
    a name is not a candidate of the diagnosis."""
    from .gap.signatures import SIGNATURES

    names = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in SIGNATURES]
    if unknown or not names:
        raise ValueError(f"unknown effect(s) {', '.join(unknown) or '(none given)'}; one of: "
                         + ", ".join(SIGNATURES))
    return names, tuple(p for p in pairs if set(p) <= set(names))


def _task_list(text: str) -> list[int]:
    """``--tasks 0,3-5,9`` → [0, 3, 4, 5, 9]; ValueError on anything else."""
    out = []
    for part in (p.strip() for p in text.split(",")):
        lo, sep, hi = part.partition("-")
        if not lo.isdigit() or (sep and not hi.isdigit()):
            raise ValueError(f"not a run number or range: {part!r} (e.g. 0,3-5,9)")
        out += list(range(int(lo), int(hi) + 1)) if sep else [int(lo)]
    return out


def _cmd_benchmark(args: argparse.Namespace) -> int:
    from .gap.harness import BenchmarkSetupError

    try:
        return _benchmark(args)
    except BenchmarkSetupError as exc:   # raised before anything is simulated
        print(f"dynweisys benchmark: {exc}", file=sys.stderr)
        return 2


def _benchmark(args: argparse.Namespace) -> int:
    chosen = tasks = None
    if args.tasks is not None:
        try:
            tasks = _task_list(args.tasks)
        except ValueError as exc:
            print(f"dynweisys benchmark --tasks: {exc}", file=sys.stderr)
            return 2
        if args.gap is None and args.replay is None:
            print("dynweisys benchmark: --tasks needs --gap or --replay", file=sys.stderr)
            return 2
    if args.resume and (args.gap is None or args.save is None):
        print("dynweisys benchmark: --resume needs --gap and --save DIR (the folder to continue)", file=sys.stderr)
        return 2
    if args.effects is not None:
        from .gap.harness import BENCHMARK_PAIRS, PLANT_PAIRS

        try:
            chosen = _gap_effects(args.effects, BENCHMARK_PAIRS if args.gap == "fake" else PLANT_PAIRS)
        except ValueError as exc:
            print(f"dynweisys benchmark --effects: {exc}", file=sys.stderr)
            return 2
    baseline_kwargs = None
    if args.baseline is not None:
        import inspect

        from .gap.diagnose import diagnose
        from .gap.harness import RICH_BASELINE

        greedy = {k: inspect.signature(diagnose).parameters[k].default for k in RICH_BASELINE}
        baseline_kwargs = dict(RICH_BASELINE) if args.baseline == "rich" else greedy
    if args.adequacy and args.replay is None:
        print("dynweisys benchmark: --adequacy needs --replay DIR", file=sys.stderr)
        return 2
    if args.replay is not None and args.adequacy:
        from .gap.harness import print_adequacy, signature_adequacy

        for d in args.replay:
            try:
                rows = signature_adequacy(d, jobs=args.jobs)
            except FileNotFoundError as exc:
                print(f"dynweisys benchmark: {exc}", file=sys.stderr)
                return 2
            if len(args.replay) > 1:
                print(f"== {d}")
            print_adequacy(rows)
        return 0
    if args.replay is not None:
        from .gap.harness import (
            plot_benchmark,
            pool_results,
            print_benchmark,
            print_pooled,
            replay_benchmark,
        )

        t0 = time.perf_counter()
        results = []
        for d in args.replay:
            try:
                results.append(replay_benchmark(d, jobs=args.jobs, baseline_kwargs=baseline_kwargs, tasks=tasks))
            except FileNotFoundError as exc:
                print(f"dynweisys benchmark: {exc}", file=sys.stderr)
                return 2
        if len(results) == 1:
            print_benchmark(results[0], time.perf_counter() - t0)
            pooled = results[0]
        else:
            for d, res in zip(args.replay, results, strict=True):
                print(f"== {d}")
                print_benchmark(res)
            try:
                print_pooled(results, [str(d) for d in args.replay], time.perf_counter() - t0)
            except ValueError as exc:
                print(f"dynweisys benchmark: {exc}", file=sys.stderr)
                return 2
            pooled = pool_results(results)
        if args.plot is not None:
            plot_benchmark(pooled, args.plot, title="pooled" if len(results) > 1 else "benchmark")
            print(f"wrote {args.plot}")
        return 0
    if args.gap == "fake":
        from .gap.harness import benchmark_main

        kw = {} if chosen is None else {"effects": chosen[0], "pairs": chosen[1]}
        benchmark_main(seed=args.seed, runs_per_effect=1 if args.quick else 2, n_null=3 if args.quick else 10,
                       twins=not args.no_twins, jobs=args.jobs, save_dir=args.save, tasks=tasks,
                       resume=args.resume, **kw)
        return 0
    if args.gap == "plant":
        from .gap.harness import PLANT_PAIRS, plant_benchmark_main

        effects = ["seal_friction", "imu_misalignment", "extra_boom_mass", "sensor_time_lag"] if args.quick else None
        pairs = () if args.quick else PLANT_PAIRS
        if chosen is not None:
            effects, pairs = chosen
        plant_benchmark_main(seed=args.seed, effects=effects, n_null=1 if args.quick else 3, pairs=pairs,
                             protocol=args.protocol, cycles=args.cycles, jobs=args.jobs,
                             twins=not args.no_twins, save_dir=args.save, baseline_kwargs=baseline_kwargs,
                             tasks=tasks, resume=args.resume)
        return 0
    from .benchmark import run_benchmark

    run_benchmark(out_dir=args.output, quick=args.quick, seed=args.seed)
    return 0


def build_parser() -> argparse.ArgumentParser:
    from .demo import CALIBRATED_UNIT
    p = argparse.ArgumentParser(prog="dynweisys", description="Dynamic, CoG-independent loader weighing.")
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("show", help="draw the loader at a pose (side view PNG)")
    s.add_argument("urdf", nargs="?", default=None, help="machine URDF (default: the bundled reference loader)")
    s.add_argument("--pose", help="PHI_BM_DEG,PHI_4_DEG (boom up is negative)")
    s.add_argument("--strokes", help="BOOM_M,BUCKET_M cylinder pin-to-pin lengths")
    s.add_argument("-o", "--output", default="loader.png", type=Path)
    s.set_defaults(func=_cmd_show)

    s = sub.add_parser("demo", help="simulate a working cycle with a known payload and weigh it (the main job)")
    s.add_argument("--machine", default=None, help="machine URDF (default: the reference loader)")
    s.add_argument("--calibration", default=None, help="calibration record (default: calibration/<machine>.toml)")
    s.add_argument("--payload", type=float, default=1024.0, help="known payload [kg] (thesis test weights 306/1024/1524/1724)")
    s.add_argument("--seed", type=int, default=0, help="seed of the scenario and the sensor noise")
    s.add_argument("--unit", type=int, default=CALIBRATED_UNIT,
                   help=f"simulated machine unit (as-built draw, sensor errors); default {CALIBRATED_UNIT}, the unit "
                        "the committed calibration records were made on")
    s.add_argument("--effects", default="realistic", help="plant effects: realistic, none, or a comma list")
    s.add_argument("-o", "--output", default="demo_out", type=Path, help="output folder")
    s.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=_cmd_demo)

    s = sub.add_parser("weigh", help="weigh a recording (own format, CSV with --mapping, or MDF4)")
    s.add_argument("recording")
    s.add_argument("--machine", default=None)
    s.add_argument("--calibration", default=None)
    s.add_argument("--mapping", default=None, help="channel mapping (JSON/TOML) for CSV or MDF4 files")
    s.add_argument("--model", choices=("reduced", "full"), default="reduced")
    s.add_argument("--no-friction", action="store_true")
    s.add_argument("--progress", action="store_true", help="stream sample by sample with a progress bar")
    s.add_argument("--plot", action="store_true")
    s.add_argument("-o", "--output", default="payload.csv")
    s.set_defaults(func=_cmd_weigh)

    s = sub.add_parser("simulate", help="run a plant scenario and write a recording + ground truth")
    s.add_argument("scenario")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--machine", default=None)
    s.add_argument("--effects", default=None, help="realistic, none, or a comma list (default: the scenario's)")
    s.add_argument("-o", "--output", default="sim_out", type=Path)
    s.add_argument("-q", "--quiet", action="store_true")
    s.set_defaults(func=_cmd_simulate)

    s = sub.add_parser("calibrate", help="fit one calibration procedure from recordings")
    s.add_argument("procedure")
    s.add_argument("recordings", nargs="+")
    s.add_argument("--machine", default=None)
    s.add_argument("-o", "--output", default=None)
    s.add_argument("--plot", action="store_true")
    s.set_defaults(func=_cmd_calibrate)

    s = sub.add_parser("diagnose", help="diagnose the sim-to-real gap on recordings with a known payload "
                                        "(with a test weight, only the lifts the weighing logic detects count)")
    s.add_argument("recordings", nargs="+")
    s.add_argument("--machine", default=None)
    s.add_argument("--calibration", default=None)
    s.add_argument("--payload", type=float, nargs="+", required=True, metavar="KG",
                   help="known payload of the recordings [kg] (0 = empty): one value for all, or one per "
                        "recording in their order, given after the recordings (e.g. an empty and a loaded "
                        "recording: dynweisys diagnose empty.csv loaded.csv --payload 0 1024; "
                        "two or more payloads let the diagnosis test that a fitted effect is the same with "
                        "and without the test weight)")
    s.add_argument("--reference", nargs="+", default=None, metavar="RECORDING",
                   help="recordings of the machine in a reference state (e.g. after commissioning): the report "
                        "gives each named effect's coefficients on them and its change since, the part of a "
                        "background both share taken off")
    s.add_argument("--reference-payload", type=float, nargs="+", default=None, metavar="KG",
                   help="known payload of the reference recordings [kg]: one value for all, or one per recording")
    s.add_argument("-o", "--output", default="diagnosis", type=Path)
    s.add_argument("--lowpass", type=float, default=None, metavar="HZ",
                   help="low-pass the payload error and the signatures before fitting (slow effects judged as a "
                        "cycle median sees them; the plant benchmark uses 2 Hz)")
    s.set_defaults(func=_cmd_diagnose)

    s = sub.add_parser("import", help="convert a CSV/MDF4 logger file to the project's recording format")
    s.add_argument("source")
    s.add_argument("--mapping", default=None)
    s.add_argument("-o", "--output", required=True)
    s.set_defaults(func=_cmd_import)

    s = sub.add_parser("benchmark", help="reproduce the thesis' evaluation on the plant (long)")
    s.add_argument("-o", "--output", default="benchmark_out", type=Path)
    s.add_argument("--quick", action="store_true", help="a small version (minutes)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--gap", choices=("fake", "plant"), default=None,
                   help="instead: the withheld-effect benchmark of the gap diagnosis (issue #9) on the fake "
                        "plant (a minute) or on the real plant (about two minutes per run with its twin)")
    s.add_argument("--jobs", type=int, default=1, help="with --gap: runs in parallel (forked processes)")
    s.add_argument("--no-twins", action="store_true",
                   help="with --gap: skip the twin runs without the withheld effect (half the time; no gap "
                        "shrink, no detectability)")
    s.add_argument("--protocol", choices=("cycles", "sweeps", "both"), default="sweeps",
                   help="with --gap plant: the recordings of each run, the diagnosis protocol (sweeps: boom "
                        "sweeps, bucket sweep, drive; 2 min per payload; the default) or working cycles")
    s.add_argument("--cycles", type=int, default=2,
                   help="with --gap plant --protocol cycles|both: working cycles per payload and run (each ≈ 33 s; "
                        "more cycles, more time blocks for the significance test)")
    s.add_argument("--effects", default=None, metavar="NAME,…",
                   help="with --gap: withhold only these effects of the registry (comma list; the pairs "
                        "only where both are in it), e.g. --effects swinging_payload --cycles 4")
    s.add_argument("--save", type=Path, default=None, metavar="DIR",
                   help="with --gap: keep every run's residual tables in DIR (for --replay)")
    s.add_argument("--resume", action="store_true",
                   help="with --gap --save DIR: continue a benchmark that was cut off (same options): the runs "
                        "DIR holds are loaded, the others simulated")
    s.add_argument("--tasks", default=None, metavar="I,J-K",
                   help="with --gap: simulate only these runs of the benchmark, with the full benchmark's draws "
                        "(numbers as printed after '#': the singles in --effects order, the pairs, the no-effect "
                        "runs); with --replay: score only these")
    s.add_argument("--baseline", choices=("greedy", "rich"), default=None,
                   help="with --gap plant or --replay: the baseline correction fitted on the no-effect runs, "
                        "as a diagnosis (greedy: significance-tested; the default) or rich (forward selection "
                        "while the held-out gain is positive, up to eight effects: absorbs more of the "
                        "chain's own gap); --replay keeps the saved runs' setting unless given")
    s.add_argument("--replay", type=Path, nargs="+", default=None, metavar="DIR",
                   help="instead: re-diagnose and score the runs a --gap --save DIR kept (minutes, no "
                        "simulation); several DIRs (e.g. other seeds): each, then all their runs pooled")
    s.add_argument("--plot", type=Path, default=None, metavar="PNG",
                   help="with --replay: also draw the confusion matrix and each single run's added "
                        "against left payload error (pooled over several DIRs) into PNG")
    s.add_argument("--adequacy", action="store_true",
                   help="with --replay: instead of scoring, how well each signature explains what each "
                        "withheld effect added (its twin difference; R² per candidate): which signatures "
                        "miss the plant's physics, which effects these recordings cannot tell apart")
    s.set_defaults(func=_cmd_benchmark)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
