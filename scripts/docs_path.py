"""Run the path of docs/navsim.md ("The path, step by step") as written: every bash block marked
``<!-- path: NAME -->`` (or ``<!-- path: NAME v1 -->`` / ``v2`` for one NAVSIM version), in order, one bash process
per step, the variables a step exports carried to the next.  The docs' commands are the only commands run, so
this checks that they work (tests/test_navsim_path.py) and times each step.

    python scripts/docs_path.py --list                                  # the steps, for the NAVSIM found
    python scripts/docs_path.py --log-dir outputs/path                  # the docs' sizes
    python scripts/docs_path.py --set SCENES=76 --set SPLIT_FRACTIONS=70,4,2 --set EPOCHS=1 --log-dir /tmp/p

Needs what the docs' step 0 needs: ``NAVSIM_DEVKIT_ROOT`` (NAVSIM v1.1 or main), the NAVSIM environment's
``python`` (``PYTHON``, default the one running this) with cophy-agent installed.  ``--set NAME=VALUE`` sets a
variable the blocks read with a default (``${SCENES:-120}``); the version (``--navsim``) defaults to the one
``NAVSIM_DEVKIT_ROOT`` holds.  Writes LOG_DIR/NN_NAME.log per step and LOG_DIR/steps.json (name, seconds, exit
code); stops at the first step that fails, printing the end of its log.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Dict, List, NamedTuple, Optional

ROOT = Path(__file__).resolve().parents[1]
MARKER = re.compile(r"^<!--\s*path:\s*(?P<name>[\w-]+)(?:\s+(?P<version>v1|v2))?\s*-->\s*$")
# variables bash sets itself: never carried from one step to the next
SHELL_OWN = {"BASHOPTS", "SHELLOPTS", "BASH_VERSINFO", "EUID", "PPID", "UID", "PWD", "OLDPWD", "SHLVL", "_"}


class Step(NamedTuple):
    name: str
    version: Optional[str]  # None: both NAVSIM versions
    script: str
    line: int  # the marker's line in the doc (1-based)


def read_steps(doc: Path) -> List[Step]:
    """The marked bash blocks of ``doc`` in order; a marker must be followed by a ```bash fence."""
    lines = doc.read_text().splitlines()
    steps, i = [], 0
    while i < len(lines):
        match = MARKER.match(lines[i].strip())
        if not match:
            i += 1
            continue
        if i + 1 >= len(lines) or lines[i + 1].strip() != "```bash":
            raise ValueError(f"{doc}:{i + 1}: a path marker must be followed by a ```bash block")
        end = i + 2
        while end < len(lines) and lines[end].strip() != "```":
            end += 1
        if end == len(lines):
            raise ValueError(f"{doc}:{i + 2}: the bash block of step {match['name']!r} is not closed")
        steps.append(Step(match["name"], match["version"], "\n".join(lines[i + 2 : end]) + "\n", i + 1))
        i = end + 1
    names = [s.name + (s.version or "") for s in steps]
    if len(set(names)) != len(names):
        raise ValueError(f"{doc}: a path step name repeats: {names}")
    return steps


def navsim_version(devkit_root: str) -> str:
    """'v2' for NAVSIM main (it has run_pdm_score_one_stage.py), 'v1' for v1.1."""
    scripts = Path(devkit_root) / "navsim" / "planning" / "script"
    if not (scripts / "run_pdm_score.py").is_file():
        raise SystemExit(f"NAVSIM_DEVKIT_ROOT={devkit_root!r} is not a NAVSIM checkout (no run_pdm_score.py)")
    return "v2" if (scripts / "run_pdm_score_one_stage.py").is_file() else "v1"


def _parse_sets(pairs: List[str]) -> Dict[str, str]:
    out = {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        if not sep or not re.fullmatch(r"[A-Z_][A-Z0-9_]*", name):
            raise SystemExit(f"--set expects NAME=VALUE with an upper-case shell name, got {pair!r}")
        out[name] = value
    return out


def _carry(state: Path) -> str:
    """bash lines that save the exported variables to ``state`` (bash's own left out)."""
    own = "|".join(sorted(SHELL_OWN))
    return f"export -p | grep -Ev '^declare -[-a-zA-Z]* ({own}|BASH_[A-Z_]*)(=|$)' > '{state}'\n"


def run_steps(steps: List[Step], env: Dict[str, str], log_dir: Path, tail: int = 60) -> List[dict]:
    """Each step in ``bash -euo pipefail`` from the repo root with the variables of the steps before; returns the
    records written to LOG_DIR/steps.json.  Stops at the first failing step."""
    log_dir.mkdir(parents=True, exist_ok=True)
    state = log_dir / "state.sh"
    state.write_text("")
    records: List[dict] = []
    for n, step in enumerate(steps):
        log = log_dir / f"{n:02d}_{step.name}.log"
        script = f"set -euo pipefail\nsource '{state}'\n{step.script}{_carry(state)}"
        print(f"== step {n}: {step.name} (docs line {step.line})", flush=True)
        start = time.time()
        with open(log, "w") as out:
            done = subprocess.run(["bash", "-c", script], cwd=ROOT, env=env, stdout=out, stderr=subprocess.STDOUT)
        rc = done.returncode
        seconds = round(time.time() - start, 1)
        records.append({"step": step.name, "version": step.version, "seconds": seconds, "rc": rc, "log": str(log)})
        (log_dir / "steps.json").write_text(json.dumps(records, indent=2))
        print(f"   {'ok' if rc == 0 else f'FAILED (exit {rc})'} in {seconds} s, log {log}", flush=True)
        if rc != 0:
            print("".join(log.read_text().splitlines(keepends=True)[-tail:]), file=sys.stderr)
            break
    return records


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--doc", default=str(ROOT / "docs" / "navsim.md"), help="the markdown file with the path")
    p.add_argument("--navsim", choices=["v1", "v2", "auto"], default="auto", help="which version's steps to run")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="a variable for the blocks")
    p.add_argument("--only", action="append", default=[], metavar="STEP", help="run only these steps (repeatable)")
    p.add_argument("--log-dir", default="", help="step logs and steps.json (default: a temporary folder)")
    p.add_argument("--list", action="store_true", help="print the steps and stop")
    args = p.parse_args(argv)
    steps = read_steps(Path(args.doc))
    version = args.navsim
    if version == "auto":
        devkit = os.environ.get("NAVSIM_DEVKIT_ROOT", "")
        if not devkit:
            raise SystemExit("set NAVSIM_DEVKIT_ROOT (the NAVSIM checkout), or --navsim v1 / v2 with --list")
        version = navsim_version(devkit)
    steps = [s for s in steps if s.version in (None, version)]
    if args.only:
        unknown = set(args.only) - {s.name for s in steps}
        if unknown:
            names = [s.name for s in steps]
            raise SystemExit(f"--only: no step {sorted(unknown)} for NAVSIM {version}; its steps: {names}")
        steps = [s for s in steps if s.name in args.only]
    if args.list:
        for s in steps:
            print(f"{s.name:<14} {s.version or 'v1+v2'}  (docs line {s.line})")
        return 0
    env = dict(os.environ, **_parse_sets(args.set))
    env.setdefault("PYTHON", sys.executable)
    # the NAVSIM environment's console scripts (cophy) first, as in an activated environment
    if os.path.isabs(env["PYTHON"]):
        env["PATH"] = os.pathsep.join([str(Path(env["PYTHON"]).parent), env.get("PATH", "")])
    log_dir = Path(args.log_dir or tempfile.mkdtemp(prefix="cophy_docs_path_"))
    records = run_steps(steps, env, log_dir)
    failed = [r for r in records if r["rc"] != 0]
    total = sum(r["seconds"] for r in records)
    print(f"NAVSIM {version}: {len(records) - len(failed)} of {len(steps)} steps passed in {total:.0f} s; {log_dir}")
    return 1 if failed or len(records) < len(steps) else 0


if __name__ == "__main__":
    sys.exit(main())
