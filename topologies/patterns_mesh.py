"""2-D mesh patterns of the thesis' Chapter 3 (registered into :data:`patterns.PATTERNS`)."""
from __future__ import annotations
