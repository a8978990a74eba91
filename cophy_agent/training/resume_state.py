"""What a checkpoint must hold beyond weights and optimiser so that a resumed run trains as the uninterrupted one.

Lightning restores the weights, the optimiser, the schedule and the loop counters, but not the random streams:
a run resumed from ``last.ckpt`` would shuffle its batches, draw the shortlist's random candidates
(``wm_explore``), L_coll's candidates (``collision_probe``) and GRPO's samples from wherever the new process's
generators stand, and so train other weights than the run that was never interrupted.  ``capture`` records the
process's generators (Python, NumPy, torch, CUDA when initialised) and the agent's own (``resume_state()``, where
it has one: the probe's generator, GRPO's buffer of the last batches' groups); ``restore`` puts them back.
tests/test_training_eval.py checks that a 2-epoch run interrupted after its first epoch and resumed ends with
the uninterrupted run's weights, bit for bit.
"""

from __future__ import annotations

import random
import warnings
from typing import Any, Dict

import numpy as np
import torch


def capture(agent) -> Dict[str, Any]:
    """The random state of this process and ``agent`` (its ``resume_state()``, if it has one)."""
    kind, keys, pos, has_gauss, gauss = np.random.get_state()
    state: Dict[str, Any] = {  # tensors and plain types only: checkpoints are read with weights_only=True
        "python": random.getstate(),
        "numpy": (kind, torch.from_numpy(keys.astype(np.int64)), int(pos), int(has_gauss), float(gauss)),
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    own = getattr(agent, "resume_state", None)
    if callable(own):
        state["agent"] = own()
    return state


def restore(agent, state: Dict[str, Any]) -> None:
    """Put back a state of ``capture``.  The CUDA streams only where this process has as many devices (else a warning:
    the resumed run then draws other GPU random numbers than the uninterrupted one would have)."""
    random.setstate(state["python"])
    kind, keys, pos, has_gauss, gauss = state["numpy"]
    np.random.set_state((kind, keys.numpy().astype(np.uint32), pos, has_gauss, gauss))
    torch.set_rng_state(state["torch"])
    cuda = state.get("cuda")
    if cuda is not None:
        if torch.cuda.is_available() and torch.cuda.device_count() == len(cuda):
            torch.cuda.set_rng_state_all(cuda)
        else:
            here = torch.cuda.device_count() if torch.cuda.is_available() else 0
            warnings.warn(
                f"the checkpoint holds the random streams of {len(cuda)} CUDA device(s) and this process has {here}: "
                "they are not restored, so the resumed run draws other GPU random numbers than the uninterrupted one",
                stacklevel=2,
            )
    if "agent" in state:
        load = getattr(agent, "load_resume_state", None)
        if not callable(load):
            raise ValueError(
                f"the checkpoint holds the resume state of an agent with its own random streams, but "
                f"{type(agent).__name__} has no load_resume_state(): resume it with the agent that wrote it"
            )
        load(state["agent"])
