"""`arm-testbed bench`: performance figures, each a ratio against a baseline run beside it."""

from __future__ import annotations

import json
import sys

from arm_testbed.errors import InputError


def _keys(text: str | None) -> list[str] | None:
    from arm_testbed.experiments.bench import KEYS

    if not text:
        return None
    keys = [k.strip() for k in text.split(",") if k.strip()]
    bad = [k for k in keys if k not in KEYS]
    if bad or not keys:
        raise InputError("command line", "--only",
                         f"unknown row(s) {', '.join(bad) or text!r}; choose from {', '.join(KEYS)}")
    return keys


def main(args) -> int:
    from arm_testbed.experiments import bench

    keys = _keys(args.only)
    if args.out is not None and args.out.exists() and args.out.is_dir():
        raise InputError(str(args.out), None, "is a folder; --out takes a file name")
    if args.out is not None:
        from arm_testbed import paths

        paths.check_new(args.out, args.force)
    if args.profile:
        if not (args.profile_duration > 0):
            raise InputError("command line", "--profile-duration", "must be > 0")
        print(bench.profile(args.profile_duration))
        return 0
    result = bench.run(keys, quick=args.quick)
    data = result.to_json()
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(data, indent=1) + "\n")
        print(f"bench: wrote {args.out}", file=sys.stderr)
    print(json.dumps(data) if args.json else bench.markdown(data))
    return 1 if result.failed else 0
