"""The numbers the paper quotes, shipped as hopper/data/paper_reference.json.

Tao, Wilson & Weeks, Phys. Rev. E 104, 044909 (2021), arXiv:2104.01698; every
entry of the file names the figure, table or paragraph it comes from.
"""

from __future__ import annotations

import json
from functools import lru_cache
from importlib import resources


@lru_cache(maxsize=1)
def load() -> dict:
    """The reference data as a dict (parsed once)."""
    text = resources.files("hopper").joinpath("data/paper_reference.json").read_text(encoding="utf-8")
    return json.loads(text)
