"""`make fuzz`: every fuzz target at 10⁵ inputs (bounded in count, seeded, in process, no network), and a
table of what each took and how it held. Exit 1 if a property broke."""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from tests.fuzz.harness import TARGETS, FuzzReport, run_target


def _companion(target: str, seed: int, n: int) -> FuzzReport:
    """Flights until ``n`` frames went in (a flight takes what it can before it ends)."""
    total = FuzzReport(target, 0, 0, 0, 0.0, "")
    flights, exits = 0, dict[str, int]()
    while total.inputs < n and flights < 400:
        r = run_target(target, seed + flights, min(n - total.inputs, 3000))
        flights += 1
        total.inputs += r.inputs
        total.rejected += r.rejected
        total.expected_invalid += r.expected_invalid
        total.wall_s += r.wall_s
        code = r.outcome.split(":")[0]
        exits[code] = exits.get(code, 0) + 1
        total.target = r.target
    total.outcome = f"held over {flights} flights: " + ", ".join(f"{k} ×{v}" for k, v in sorted(exits.items()))
    return total


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.fuzz", description=__doc__.splitlines()[0])
    p.add_argument("--inputs", type=int, default=100_000, help="inputs per target (default 10^5)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--out", default="out/bench", help="where fuzz.md goes")
    args = p.parse_args(argv)
    if not 1 <= args.inputs <= 10_000_000:
        p.error("--inputs must be 1 - 10^7")
    rows, failed = [], []
    for target in TARGETS:
        t0 = time.perf_counter()
        try:
            if target.startswith("companion"):
                r = _companion(target, args.seed, args.inputs)
            else:
                r = run_target(target, args.seed, args.inputs)
            rows.append(r)
            print(f"{r.target}: {r.inputs} inputs, {r.rejected} counted as rejected ({r.expected_invalid} held no "
                  f"valid frame), {r.rate:.0f}/s; {r.outcome}", flush=True)
        except AssertionError as exc:
            failed.append(f"{target}: {exc}")
            print(f"{target}: PROPERTY BROKEN after {time.perf_counter() - t0:.1f} s: {exc}", flush=True)
    lines = ["# Fuzz", "", f"`make fuzz`: {args.inputs} inputs per target, seed {args.seed}, in process (no network). "
             "Properties: no exception, nothing non-finite sent, physics on time, every reject counted "
             "(tests/fuzz/harness.py).", "",
             "| target | inputs | counted as rejected | held no valid frame | inputs/s | outcome |",
             "|---|---|---|---|---|---|"]
    lines += [f"| {r.target} | {r.inputs} | {r.rejected} | {r.expected_invalid} | {r.rate:.0f} | {r.outcome} |"
              for r in rows]
    lines += [f"| {f} | | | | | BROKEN |" for f in failed]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "fuzz.md").write_text("\n".join(lines) + "\n")
    print(f"written: {out}/fuzz.md")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
