"""Rewrite the ``config:`` block of ``cophy_agent/navsim_configs/agent/cophy.yaml`` from ``CoPhyConfig``.

Every field of the dataclass is listed with its default (paper preset), its section header and its comment,
in source order; path fields (``*_path``, ``*_dir``, ``*_checkpoint``) read an environment variable
``COPHY_<FIELD>`` (empty when unset), so the yaml holds no absolute path.  The lines above ``config:`` are kept.

    python scripts/sync_navsim_agent_yaml.py           # rewrite the yaml
    python scripts/sync_navsim_agent_yaml.py --check   # exit 1 when the yaml is out of date
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cophy_agent.config import CoPhyConfig, is_path_field  # noqa: E402

YAML_PATH = ROOT / "cophy_agent" / "navsim_configs" / "agent" / "cophy.yaml"
CONFIG_SOURCE = ROOT / "cophy_agent" / "config.py"
HEADER_END = "config:\n  _target_: cophy_agent.config.CoPhyConfig\n  _convert_: 'all'\n"
EXACT_COMMENTS = {"camera_crop_rows": "28 / 1080: ", "camera_crop_cols_side": "416 / 1920: "}


def config_block() -> str:
    """The yaml lines of every CoPhyConfig field, grouped by the source's section headers."""
    cfg = CoPhyConfig()
    names = {f.name for f in dataclasses.fields(CoPhyConfig)}
    source = CONFIG_SOURCE.read_text()
    body = source.split("class CoPhyConfig:", 1)[1].split("# ---- derived values", 1)[0]
    lines, seen = [], set()
    for line in body.splitlines():
        header = re.match(r"    # ---- (.*?) -*$", line)
        if header:
            lines.append(f"\n  # ---- {header.group(1)}")
            continue
        field = re.match(r"    ([a-z_0-9]+): [^=]+?= .*?(?:  # (.*))?$", line)
        if field and field.group(1) in names:
            name, comment = field.group(1), field.group(2) or ""
            value = getattr(cfg, name)
            if is_path_field(name):
                text = f'${{oc.env:COPHY_{name.upper()},""}}'
                comment = f"env COPHY_{name.upper()}" + (f"; {comment}" if comment else "")
            else:
                text = json.dumps(list(value) if isinstance(value, tuple) else value)
                comment = EXACT_COMMENTS.get(name, "") + comment
            lines.append(f"  {name}: {text}" + (f"  # {comment}" if comment else ""))
            seen.add(name)
            continue
        note = re.match(r"    # (.*)", line)
        if note:
            lines.append(f"  # {note.group(1)}")
    missing = names - seen
    if missing:  # fields whose definition spans lines: list them at the end rather than drop them
        lines.append("\n  # ---- other fields")
        for name in sorted(missing):
            value = getattr(cfg, name)
            lines.append(f"  {name}: {json.dumps(list(value) if isinstance(value, tuple) else value)}")
    return "\n".join(lines) + "\n"


def render() -> str:
    text = YAML_PATH.read_text()
    if HEADER_END not in text:
        raise SystemExit(f"{YAML_PATH}: the `config:` header ({HEADER_END!r}) is missing; restore it first")
    return text.split(HEADER_END, 1)[0] + HEADER_END + config_block()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 when the yaml differs from CoPhyConfig")
    args = parser.parse_args()
    new = render()
    if args.check:
        if new != YAML_PATH.read_text():
            print(f"{YAML_PATH} is out of date: run python scripts/sync_navsim_agent_yaml.py", file=sys.stderr)
            return 1
        return 0
    YAML_PATH.write_text(new)
    print(f"wrote {YAML_PATH}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
