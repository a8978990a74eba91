"""The readers of the public driving-VQA formats, by source name (``--source NAME=PATH``)."""

from __future__ import annotations

from cophy_agent.cognition.vqa.drama import read_drama
from cophy_agent.cognition.vqa.drivelm import read_drivelm
from cophy_agent.cognition.vqa.lingoqa import read_lingoqa
from cophy_agent.cognition.vqa.llava_style import read_drivegpt4
from cophy_agent.cognition.vqa.nuscenes_qa import read_nuscenes_qa

READERS = {
    "drivelm": read_drivelm,
    "nuscenes_qa": read_nuscenes_qa,
    "drama": read_drama,
    "lingoqa": read_lingoqa,
    "drivegpt4": read_drivegpt4,
}
