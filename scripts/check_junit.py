"""Fails unless a pytest JUnit XML report has passed tests and no test that was skipped for a missing NAVSIM.

    python scripts/check_junit.py REPORT.xml [--label NAME]

`make test-navsim` runs it after the NAVSIM tests of each environment: pytest exits 0 when every test is skipped,
which would hide an environment in which NAVSIM does not import.
"""

from __future__ import annotations

import argparse
import sys
import xml.etree.ElementTree as ET

NAVSIM_SKIP = "not importable"  # the skip reason of tests/test_navsim_*.py when NAVSIM or nuplan-devkit is missing


def counts(path: str) -> dict:
    root = ET.parse(path).getroot()
    out = {"passed": 0, "failed": 0, "errors": 0, "skipped": 0, "navsim_skips": 0}
    for case in root.iter("testcase"):
        if case.find("failure") is not None:
            out["failed"] += 1
        elif case.find("error") is not None:
            out["errors"] += 1
        elif case.find("skipped") is not None:
            out["skipped"] += 1
            skip = case.find("skipped")
            if NAVSIM_SKIP in (skip.get("message") or "") + (skip.text or ""):
                out["navsim_skips"] += 1
        else:
            out["passed"] += 1
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("report")
    parser.add_argument("--label", default="")
    args = parser.parse_args(argv)
    c = counts(args.report)
    label = f"{args.label}: " if args.label else ""
    # the plain closing line 'N passed, N failed, N skipped' (errors count as failed)
    print(f"{label}{c['passed']} passed, {c['failed'] + c['errors']} failed, {c['skipped']} skipped")
    if c["failed"] or c["errors"]:
        return 1
    if c["passed"] == 0:
        print(f"{label}no test passed (all skipped?): NAVSIM is not usable in this environment", file=sys.stderr)
        return 1
    if c["navsim_skips"]:
        print(f"{label}{c['navsim_skips']} tests skipped because NAVSIM does not import", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
