"""Print per-clip stats and complexity of motion files: python -m omnixtreme.motion.inspect <path>... [--no-cache]"""

from __future__ import annotations

import argparse

from omnixtreme.motion.complexity import METRICS
from omnixtreme.motion.library import MotionLibrary

_SHORT = {"max_joint_vel": "qd_max", "max_joint_acc": "qdd_max", "max_joint_jerk": "jerk_max",
          "max_com_vz": "com_vz", "airborne_ratio": "airborne", "contact_switch_hz": "switch_hz"}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m omnixtreme.motion.inspect", description=__doc__)
    parser.add_argument("paths", nargs="+", help="motion files or folders (.csv Unitree, .npz mjlab)")
    parser.add_argument("--control-dt", type=float, default=0.02, help="resampling period [s]")
    parser.add_argument("--no-cache", action="store_true", help="do not read or write data/cache")
    parser.add_argument("--skip-invalid", action="store_true", help="report bad clips instead of stopping")
    args = parser.parse_args(argv)
    lib = MotionLibrary.load(args.paths, control_dt=args.control_dt, cache_dir=None if args.no_cache else "data/cache",
                             skip_invalid=args.skip_invalid)
    width = max(len(n) for n in lib.clip_names)
    header = f"{'clip':<{width}}  {'fps':>5} {'frames':>6} {'sec':>6}  " + " ".join(f"{_SHORT[m]:>9}" for m in METRICS)
    print(header + f" {'score':>6} {'floor_cm':>8} {'stance_pitch':>12}")
    for c in range(lib.num_clips):
        row = lib.complexity.row(c)
        print(f"{lib.clip_names[c]:<{width}}  {float(lib.clip_fps_source[c]):5.1f} {int(lib.clip_num_frames[c]):6d} "
              f"{float(lib.clip_durations[c]):6.2f}  " + " ".join(f"{row[m]:9.3f}" for m in METRICS)
              + f" {row['score']:6.3f} {100 * float(lib.clip_floor_levels[c]):8.1f}"
              f" {float(lib.clip_stance_foot_pitch[c]):12.1f}")
    print("floor_cm: the clip's stance level as stored (training grounds clips off by more than 0.5 cm); stance_pitch:"
          " median pitch of the feet on the floor [deg], below about -8 the clip stands heel-up (not trackable flat)")
    stats = lib.load_stats
    print(f"\n{lib}\n{lib.bytes_per_clip_second:.0f} bytes per clip-second; load {stats.seconds:.2f} s "
          f"({stats.cache_hits} cached, {stats.processed} processed, {len(stats.skipped)} skipped)")
    for msg in stats.skipped:
        print("skipped:", msg)


if __name__ == "__main__":
    main()
