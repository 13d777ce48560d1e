"""Does this machine reproduce the reference rollout bit for bit? Or rewrite the stored values.

Runs the cases of :mod:`tmskills.reference_rollout` (plan, IK, 1,000 ticks of the compiled
loop) and compares their exact results with ``tests/reference_rollout.json``:

    python scripts/reference_rollout.py            # check this machine (exit 1 if it differs)
    python scripts/reference_rollout.py --json     # print this machine's fingerprints as JSON
    python scripts/reference_rollout.py --write    # store this machine's as the reference

``--write`` is for a change that is meant to change the physics or the plans (contact model,
solver settings, planner): run it on a machine that matches today's reference first, rewrite,
and commit the JSON with the change. ``docs/reproducibility.md`` says which machines agree.
"""

from __future__ import annotations

import argparse
import json
import sys

from tmskills import reference_rollout as ref


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--json", action="store_true", help="print the fingerprints as JSON and exit")
    mode.add_argument("--write", action="store_true", help=f"rewrite {ref.STORED}")
    args = parser.parse_args(argv)

    computed = ref.fingerprints()
    if args.json:
        print(json.dumps(computed, sort_keys=True))
        return 0
    if args.write:
        ref.STORED.write_text(
            json.dumps({"environment": ref.environment(), "cases": computed}, indent=2, sort_keys=True) + "\n"
        )
        print(f"wrote {ref.STORED}")
        return 0
    stored = ref.load_stored()
    diffs = ref.differences(computed, stored["cases"])
    print(json.dumps({"this machine": ref.environment(), "stored on": stored["environment"]}, indent=2))
    if not diffs:
        print(f"bit-identical to the reference ({len(computed)} cases, {ref.TICKS} ticks each)")
        return 0
    print("differs from the reference:\n  " + "\n  ".join(diffs))
    return 1


if __name__ == "__main__":
    sys.exit(main())
