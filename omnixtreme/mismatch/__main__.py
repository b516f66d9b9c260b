"""CLI: python -m omnixtreme.mismatch diagnose recording=<file.npz> [plant=<yaml>] out=<dir>
        python -m omnixtreme.mismatch benchmark out=<dir> [cases=N seed=S duration=SECONDS controls=N docs=true|false]
                                                 [floating=N out_of_library=true|false]
                                                 [floating_policy=<expert.safetensors> floating_motion=<clip>]
                                                 [floating_kd_steps=true|false]

benchmark: `cases` concealed library-effect cases (cycling through every fitted effect), `controls` clean
controls and two out-of-library effects; docs=true (default) writes docs/results/mismatch.{json,md}.
floating=N (default 0) adds N floating-base cases (robot standing on the floor: mass_offset, ground_friction,
clean control in turn) -> docs/results/mismatch_floating.{json,md}; out_of_library=false skips those two.
floating_policy + floating_motion (optional floating_clip=I): the floating cases are that exported tracking expert
following the clip (looped, random start frame per case) instead of standing -> docs/results/mismatch_policy.{json,md}.
floating_kd_steps=true: the standing recordings step kd in 5-s blocks, as the gantry ones (default: constant kd)."""

from __future__ import annotations

import sys
import time


def _parse(args: list[str]) -> dict[str, str]:
    kv = {}
    for a in args:
        if "=" not in a:
            raise SystemExit(f"expected key=value, got '{a}'\n{__doc__}")
        k, v = a.split("=", 1)
        kv[k] = v
    return kv


def _flag(kv: dict[str, str], key: str, default: bool) -> bool:
    """A true/false argument; anything else is one error naming it (a typo must not flip it silently)."""
    value = kv.get(key, str(default)).lower()
    if value not in ("true", "false"):
        raise SystemExit(f"{key}={kv[key]!r}: expected true or false\n{__doc__}")
    return value == "true"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] not in ("diagnose", "benchmark"):
        print(__doc__)
        return 2
    kv = _parse(argv[1:])
    if argv[0] == "diagnose":
        from omnixtreme.mismatch.diagnose import diagnose
        from omnixtreme.mismatch.plant import Plant, PlantConfig
        from omnixtreme.mismatch.recording import load_recording
        from omnixtreme.mismatch.report import write_report

        if "recording" not in kv or "out" not in kv:
            raise SystemExit(f"diagnose needs recording=<file.npz> and out=<dir>\n{__doc__}")
        t0 = time.time()
        plant = Plant(PlantConfig.load(kv.get("plant")))
        rec = load_recording(kv["recording"], plant.robot.joint_names)
        diag = diagnose(plant, rec)
        path = write_report(diag, rec, plant.robot, kv["out"])
        r = diag.report
        print(f"verdict: {r['verdict']}; effects: {[(e['effect'], e['joints']) for e in r['effects']]}; "
              f"held-out improvement {r['fit']['improvement']:.0%}; {time.time() - t0:.1f} s -> {path}")
        return 0
    from omnixtreme.mismatch.benchmark import run_benchmark

    run_benchmark(out=kv.get("out", "outputs/mismatch_benchmark"), cases=int(kv.get("cases", 33)),
                  seed=int(kv.get("seed", 0)), duration_s=float(kv.get("duration", 60)),
                  controls=int(kv.get("controls", 6)), write_docs=_flag(kv, "docs", True),
                  floating=int(kv.get("floating", 0)),
                  out_of_library=_flag(kv, "out_of_library", True),
                  floating_policy=kv.get("floating_policy"), floating_motion=kv.get("floating_motion"),
                  floating_clip=int(kv.get("floating_clip", 0)),
                  floating_kd_steps=_flag(kv, "floating_kd_steps", False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
