#!/usr/bin/env python3
"""Record every scenario's `--json` summary (and `offboard perceive --json` on the fixture
frames) with one build, then compare two such records field by field, ignoring wall-clock fields.

    scripts/compare-summaries.py record OUT_DIR [--bin target/release]
    scripts/compare-summaries.py diff BEFORE_DIR AFTER_DIR

`record` writes one `<group>__<name>.json` per scenario file and one `perceive__*.json` per
fixture frame and perception config. `diff` exits 0 when every summary is the same apart from
the wall-clock fields below (numbers compared exactly, bit for bit), 1 otherwise.
"""

import argparse
import json
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent

# Scenarios whose course depends on wall-clock timing even on the simulated clock (planners
# discovering robots, claiming them, taking over after a crash, and hearing their peers'
# odometry on their own threads, a crashed planner's successor coming up): only their outcome is
# compared. The same binary gives different figures for these from run to run on a loaded machine.
OUTCOME_ONLY = {
    "fleet__join_leave.json",
    "fleet__planner_failover.json",
    "fleet__swap8.json",
    "link__planner_crash.json",
}
OUTCOME_FIELDS = {"passed", "failures", "robots", "id", "reached_goal", "collision_ticks", "end_mode", "planner_sessions", "loop_stopped_on_leave"}

# Fields measured on the wall clock (they differ from run to run on the same build).
WALL_CLOCK_FIELDS = {"wall_time_s", "latency_ms", "perception_us", "qp_us", "time_us"}


def record(out: pathlib.Path, bin_dir: pathlib.Path) -> int:
    out.mkdir(parents=True, exist_ok=True)
    scenarios = sorted((ROOT / "scenarios").glob("*/*.toml"))
    for scenario in scenarios:
        name = f"{scenario.parent.name}__{scenario.stem}.json"
        for _attempt in range(3):
            run = subprocess.run(
                [str(bin_dir / "sim-bridge"), "run", str(scenario), "--json"],
                capture_output=True,
                text=True,
                cwd=ROOT,
            )
            # Exit 3 is a setup failure (a free port taken meanwhile): try again.
            if run.returncode != 3:
                break
        # Exit 1 is a failed [expect]: still a summary worth comparing.
        if run.returncode not in (0, 1):
            print(f"{scenario}: exit {run.returncode}\n{run.stderr}", file=sys.stderr)
            return 2
        (out / name).write_text(run.stdout)
        print(f"recorded {name} (exit {run.returncode})")
    frames = sorted((ROOT / "tests" / "fixtures" / "perception").glob("*.csv"))
    configs = sorted((ROOT / "config" / "perception").glob("*.toml"))
    for frame in frames:
        for config in [None, *configs]:
            args = [str(bin_dir / "offboard"), "perceive", "--frame", str(frame), "--json"]
            label = "default"
            if config is not None:
                args += ["--config", str(config)]
                label = config.stem
            run = subprocess.run(args, capture_output=True, text=True, cwd=ROOT)
            if run.returncode != 0:
                print(f"perceive {frame} {label}: exit {run.returncode}\n{run.stderr}", file=sys.stderr)
                return 2
            name = f"perceive__{frame.stem}__{label}.json"
            (out / name).write_text(run.stdout)
            print(f"recorded {name}")
    return 0


def strip_wall_clock(value):
    if isinstance(value, dict):
        return {k: strip_wall_clock(v) for k, v in value.items() if k not in WALL_CLOCK_FIELDS}
    if isinstance(value, list):
        return [strip_wall_clock(v) for v in value]
    return value


def outcome(value):
    if isinstance(value, dict):
        return {k: outcome(v) for k, v in value.items() if k in OUTCOME_FIELDS}
    if isinstance(value, list):
        return [outcome(v) for v in value]
    return value


def differences(before, after, path=""):
    if isinstance(before, dict) and isinstance(after, dict):
        for key in sorted(set(before) | set(after)):
            if key not in before or key not in after:
                yield f"{path}.{key}: only in {'after' if key in after else 'before'}"
            else:
                yield from differences(before[key], after[key], f"{path}.{key}")
    elif isinstance(before, list) and isinstance(after, list) and len(before) == len(after):
        for i, (b, a) in enumerate(zip(before, after)):
            yield from differences(b, a, f"{path}[{i}]")
    elif before != after:
        yield f"{path}: {before!r} -> {after!r}"


def diff(before_dir: pathlib.Path, after_dir: pathlib.Path) -> int:
    names = sorted({p.name for p in before_dir.glob("*.json")} | {p.name for p in after_dir.glob("*.json")})
    changed = 0
    for name in names:
        b, a = before_dir / name, after_dir / name
        if not b.exists() or not a.exists():
            print(f"{name}: missing in {'before' if not b.exists() else 'after'}")
            changed += 1
            continue
        before, after = strip_wall_clock(json.loads(b.read_text())), strip_wall_clock(json.loads(a.read_text()))
        if name in OUTCOME_ONLY:
            before, after = outcome(before), outcome(after)
        found = list(differences(before, after))
        verdict = "same" if not found else "DIFFERS"
        print(f"{name}: {verdict}{' (outcome only)' if name in OUTCOME_ONLY else ''}")
        for line in found:
            print(f"    {line}")
        changed += bool(found)
    print(f"{len(names) - changed} of {len(names)} the same")
    return 1 if changed else 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    rec = sub.add_parser("record", help="run every scenario and fixture frame, write the JSON outputs")
    rec.add_argument("out", type=pathlib.Path)
    rec.add_argument("--bin", type=pathlib.Path, default=ROOT / "target" / "release")
    dif = sub.add_parser("diff", help="compare two records, wall-clock fields ignored")
    dif.add_argument("before", type=pathlib.Path)
    dif.add_argument("after", type=pathlib.Path)
    args = parser.parse_args()
    if args.command == "record":
        return record(args.out, args.bin.resolve())
    return diff(args.before, args.after)


if __name__ == "__main__":
    sys.exit(main())
