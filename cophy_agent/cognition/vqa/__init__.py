"""Driving VQA data for the VLM teacher: readers of the public formats, one conversation schema, seeded mixing."""

from __future__ import annotations

from cophy_agent.cognition.vqa.drama import read_drama
from cophy_agent.cognition.vqa.drivelm import read_drivelm
from cophy_agent.cognition.vqa.lingoqa import read_lingoqa
from cophy_agent.cognition.vqa.llava_style import read_drivegpt4
from cophy_agent.cognition.vqa.mixing import MixConfig, SourceSpec, mix_sources
from cophy_agent.cognition.vqa.nuscenes_qa import read_nuscenes_qa
from cophy_agent.cognition.vqa.readers import READERS
from cophy_agent.cognition.vqa.schema import Conversation, read_jsonl, write_jsonl

__all__ = [
    "READERS",
    "Conversation",
    "MixConfig",
    "SourceSpec",
    "mix_sources",
    "read_drama",
    "read_drivegpt4",
    "read_drivelm",
    "read_jsonl",
    "read_lingoqa",
    "read_nuscenes_qa",
    "write_jsonl",
]
