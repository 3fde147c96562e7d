"""`maslam motion`: look inside a motion file (any supported format) or convert it to the project format."""

from __future__ import annotations

import argparse
import json
import sys

from firmware_emu.motion.loader import load_motion_file
from firmware_emu.motion.model import MotionFormatError, MotionSet
from firmware_emu.motion.project_format import save_project
from tools.errors import UsageError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    actions = parser.add_subparsers(dest="action", metavar="ACTION")
    info = actions.add_parser("info", help="list the pages: number, name, steps, duration, next, exit")
    info.add_argument("file", metavar="FILE", help="project .json, RoboPlus .mtn or Motion512 .bin")
    info.add_argument("--json", action="store_true", help="machine-readable output")
    convert = actions.add_parser("convert", help="write a motion file in the project JSON format")
    convert.add_argument("file", metavar="FILE")
    convert.add_argument("output", metavar="OUT.json")
    convert.add_argument("--joints", help="comma-separated servo IDs to keep (default: all the file drives)")


def _load(path: str) -> tuple[MotionSet, list[str]]:
    try:
        return load_motion_file(path)
    except MotionFormatError as exc:
        raise UsageError(str(exc)) from None


def info_rows(motion_set: MotionSet) -> list[dict]:
    """One row per non-empty page; duration at the page's speed rate, with pauses and repeats (not `next`)."""
    rows = []
    for number in sorted(motion_set.pages):
        page = motion_set.pages[number]
        rows.append({"number": number, "name": page.name, "steps": len(page.steps), "repeat": page.repeat,
                     "speed_rate": page.speed_rate, "duration_ticks": page.duration_ticks(),
                     "duration_s": round(page.duration_s(), 3), "next": page.next, "exit": page.exit})
    return rows


def _info(args: argparse.Namespace) -> int:
    motion_set, warnings = _load(args.file)
    rows = info_rows(motion_set)
    for warning in warnings:
        print(f"warning: {warning}", file=sys.stderr)
    if args.json:
        doc = {"file": args.file, "name": motion_set.name, "joints": motion_set.joints,
               "page_blocks": motion_set.page_blocks, "pages_used": len(rows), "steps": motion_set.step_count(),
               "position_max": motion_set.position_max, "commands": motion_set.commands, "warnings": warnings,
               "pages": rows}
        print(json.dumps(doc, indent=1))
        return 0
    print(f"{args.file}: {len(rows)} pages with steps of {motion_set.page_blocks} blocks, "
          f"{motion_set.step_count()} steps, joints {motion_set.joints}")
    if motion_set.commands:
        print("commands: " + ", ".join(f"{kind} -> {page}" for kind, page in motion_set.commands.items()))
    width = max([4] + [len(r["name"]) for r in rows])
    print(f"{'page':>4}  {'name':<{width}}  {'steps':>5}  {'rep':>3}  {'rate':>5}  {'dur s':>6}  "
          f"{'next':>4}  {'exit':>4}")
    for r in rows:
        print(f"{r['number']:>4}  {r['name']:<{width}}  {r['steps']:>5}  {r['repeat']:>3}  {r['speed_rate']:>5.2f}  "
              f"{r['duration_s']:>6.3f}  {r['next']:>4}  {r['exit']:>4}")
    return 0


def _convert(args: argparse.Namespace) -> int:
    motion_set, warnings = _load(args.file)
    for warning in warnings:
        print(f"warning: {warning}", file=sys.stderr)
    if motion_set.position_max != 1023:
        raise UsageError(f"{args.file}: positions go up to {motion_set.position_max}; the project format is for "
                         f"AX-12 sets (0..1023)")
    if args.joints:
        try:
            keep = [int(j) for j in args.joints.split(",")]
        except ValueError:
            raise UsageError(f"--joints {args.joints!r}: expected comma-separated integers") from None
        missing = sorted(set(keep) - set(motion_set.joints))
        if missing:
            raise UsageError(f"--joints: {missing} are not driven by {args.file}")
        motion_set.joints = keep
        for page in motion_set.pages.values():
            page.compliance = {j: v for j, v in page.compliance.items() if j in keep}
            for step in page.steps:
                for joint in [j for j in step.positions if j not in keep]:
                    del step.positions[joint]
    try:
        save_project(motion_set, args.output)
    except (MotionFormatError, OSError) as exc:
        raise UsageError(f"cannot write {args.output}: {exc}") from None
    print(f"{args.output}: {len(motion_set.pages)} pages")
    return 0


def run(args: argparse.Namespace) -> int:
    if args.action == "info":
        return _info(args)
    if args.action == "convert":
        return _convert(args)
    raise UsageError("choose an action: info FILE [--json] | convert FILE OUT.json")
