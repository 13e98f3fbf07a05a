"""The fault table: every fault of the suite at 100 Hz, under a 25 ms overload, at 50 and 200 Hz.

Prints a table (reaction from the injection to all axes idle, against its documented
bound, in ms) and writes JSON::

    python benchmarks/fault_reactions.py --json out/fault_reactions.json
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
from pathlib import Path

from tqdm import tqdm

from mpc4wis.can.faults import FAULTS, run_fault

CONDITIONS = (
    ("100 Hz", 100.0, 0.0),
    ("100 Hz, 25 ms overload", 100.0, 0.025),
    ("50 Hz", 50.0, 0.0),
    ("200 Hz", 200.0, 0.0),
)


def _ms(value: float) -> str:
    if value != value:  # NaN: not injected
        return "–"
    return "never" if value == float("inf") else f"{value * 1e3:.0f}"


def main(argv: list[str] | None = None) -> int:
    """Run the table; exit 1 when a reaction missed its bound."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    args = parser.parse_args(argv)
    rows = []
    jobs = [(f, c) for f in FAULTS for c in CONDITIONS]
    for fault, (label, rate, overload) in tqdm(jobs, desc="faults", unit="run"):
        r = run_fault(fault, rate_hz=rate, overload_s=overload)
        rows.append(
            {
                "fault": r.fault,
                "what": fault.what,
                "condition": label,
                "rate_hz": rate,
                "overload_s": overload,
                "reported": list(r.reported),
                "detected": r.detected,
                "reaction_ms": r.reaction_s * 1e3,
                "bound_ms": r.bound_s * 1e3,
                "gap_ms": r.gap_s * 1e3,
                "within": r.within,
                "injected": r.injected,
            }
        )
    print("| fault | " + " | ".join(c[0] for c in CONDITIONS) + " |")
    print("|---|" + "---|" * len(CONDITIONS))
    for fault in FAULTS:
        cells = []
        for label, _, _ in CONDITIONS:
            row = next(x for x in rows if x["fault"] == fault.name and x["condition"] == label)
            mark = "" if row["within"] else " ✗"
            cells.append(f"{_ms(row['reaction_ms'] / 1e3)} / {_ms(row['bound_ms'] / 1e3)}{mark}")
        print(f"| {fault.name} | " + " | ".join(cells) + " |")
    missed = [x for x in rows if not x["within"]]
    for x in rows:
        if not x["injected"]:
            print(
                f"not injected: {x['fault']} at {x['condition']}: the loop stopped before "
                f"({', '.join(x['reported'])})"
            )
    print(
        f"\n{len(rows) - len(missed)} of {len(rows)} reactions within their bound "
        "(ms: measured / bound)"
    )
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        machine = {"platform": platform.platform(), "processor": platform.processor()}
        args.json.write_text(json.dumps({"machine": machine, "runs": rows}, indent=2))
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
