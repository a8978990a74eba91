"""cophy-agent: CoPhy (cognitive-physical RL for autonomous driving) as a NAVSIM agent plugin."""

from __future__ import annotations

__version__ = "0.1.0"
